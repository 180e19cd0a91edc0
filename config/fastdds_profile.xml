<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS (rmw_fastrtps_cpp) defaults for every ehra_ros process; scripts/ros_env.sh and
  ehra_ros.ros.dds_env.localhost_ros_env point FASTRTPS_DEFAULT_PROFILES_FILE here unless the
  user already set a profiles file.  ROS QoS (history, depth, reliability, durability) still
  comes from each node; this file only sets what ROS QoS cannot.

  heartbeatPeriod 100 ms (Fast DDS default 3 s): a reliable sample lost on its first
  transmission (a busy reader's shared-memory port full) is repaired when the reader learns
  of it, from a later sample or from a heartbeat.  The last samples of a topic and sparse
  ones such as /diagnostics have no later sample, so with 3 s they waited for a heartbeat
  that came after the node's 2 s acknowledgement wait at exit: lost (measured: 5 of 25
  loaded realtime runs; 0 of 25 with 100 ms).  Cost: ten heartbeats per second per writer.

  leaseAnnouncement 0.5 s (Fast DDS default 3 s): a participant that joins a running graph
  (`ehra topic`, `ros2 topic`, a user's node, a second publisher the recorder must see)
  often learns of the others only at their next periodic announcement.  Measured here: a
  fresh node saw a running publisher after 0.3 s or after ~2.6 s, about half the time each,
  so `ehra topic list` (1 s wait) missed it as often; with 0.5 s, within 0.65 s in 10 of 10.
  Cost: two discovery datagrams per second per participant.  The lease (20 s) is unchanged.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="ehra_ros_participant" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <leaseAnnouncement>
              <sec>0</sec>
              <nanosec>500000000</nanosec>
            </leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
    <data_writer profile_name="ehra_ros_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod>
          <sec>0</sec>
          <nanosec>100000000</nanosec>
        </heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
