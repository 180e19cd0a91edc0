"""The graph's first contract (bags recorded before contract 2), for reading old bags.

Contract 1 carried every vector signal as a headerless std_msgs/Float64MultiArray with a
labelled dimension and the sample time as its first field, and the scalars as std_msgs
Float64/Bool; a bag's log times were the recorder's latest /clock, so the k-th message of
each step topic belongs to step k.  Nothing publishes these any more: ehra_ros.offline.bag_analysis
reads them, and ehra_ros.offline.bag_compat turns recorded measured sensors into contract-2
messages for an FDI replay.
"""
from __future__ import annotations

RAW_SENSORS = '/ehra/sensors/raw'
MEASURED_SENSORS = '/ehra/sensors/measured'
TRUTH_STATE = '/ehra/truth/state'

SENSOR_FIELDS = ('sample_time_s', 'angle_rad', 'velocity_rad_s', 'chamber_1_pressure_Pa', 'chamber_2_pressure_Pa')
TRUTH_STATE_FIELDS = SENSOR_FIELDS + ('reference_rad',)
LAYOUTS = {RAW_SENSORS: SENSOR_FIELDS, MEASURED_SENSORS: SENSOR_FIELDS, TRUTH_STATE: TRUTH_STATE_FIELDS}
#: Contract-1 types of the topics whose type contract 2 changed.
SCALAR_TOPICS = {'/ehra/fdi/estimated_angle': 'std_msgs/msg/Float64', '/ehra/valve_command': 'std_msgs/msg/Float64'}
#: Step topics that only contract 1 has.
STEP_TOPICS = (RAW_SENSORS, MEASURED_SENSORS, TRUTH_STATE)
