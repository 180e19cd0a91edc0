"""plant node: the EHRA and servo-valve, owner of the simulation clock.

Publishes the raw sensor readings of each sample (sensor_msgs, stamped with the sample
time) and the reference, and /clock every ``clock_period_s`` of sim time (the samples carry
their own stamps, so nobody needs /clock per step; each message costs every node with
use_sim_time a callback) and at the end of the run; subscribes to the valve command and the actuator-side
faults (ehra_ros.ros.contract has the topics).

lockstep (default): sample k is published, and the plant advances to k + 1 only when it
    holds the command and the actuator faults stamped with sample k's time (paired by
    stamp: anything stamped otherwise is not used); the run equals the in-process runner
    bit for bit.
realtime: a wall-clock timer (period T / real_time_factor) advances the plant with the
    newest command received (zero-order hold; a command stamped before the one in use is
    not applied), so transport latency acts as on a rig.  The command latency (from
    publishing a sample to the arrival of the command stamped with it) is logged at the
    end as median / p99 / max.

Watchdog (fail safe and loud):
    lockstep: once sample k is published, the plant waits at most ``watchdog_wall_s`` of wall
    time for the command and actuator faults of sample k.  When it expires the valve is
    centred (0 V applied, the run does not advance further), an ERROR DiagnosticStatus
    'ehra/plant/watchdog' naming the silent node is published on /diagnostics, and the node
    exits with status 5.
    realtime: when no valve command arrived for ``watchdog_sim_s`` of sim time the plant
    applies 0 V (instead of holding the stale command) and publishes the ERROR diagnostic; it
    keeps stepping, and uses commands again (publishing an OK diagnostic) once fresh ones
    resume (a command stamped more than ``watchdog_sim_s`` before the current sample is
    stale: dropped and counted).  The run completes with status 5; the trips are in the
    bag's /diagnostics.
    The silent node is the owner of the missing input (controller: valve command,
    fault_injector: actuator faults), or, if some node's outputs have no publisher left in
    the ROS graph, that node (the root cause upstream).

Inputs (ros.graph_io.GraphIo): only the graph's own publisher's samples are used (a
foreign publisher on the command or fault topic: ERROR on /diagnostics; lockstep stops with
status 7, realtime drops its samples), and only those answering the published sample
(stamps); a command that is not finite or beyond the valve saturation is applied as 0 V.
So the watchdog sees the controller's own stamped commands only: nothing else keeps it quiet.

End stops: the vane stops inelastically at +-end_stop_angle_rad (PlantParameters); each
contact is a WARN 'ehra/plant/end_stop' on /diagnostics (OK when it leaves the stop).

Exit status: 0 run complete, 3 start-up failed or timed out, 5 watchdog (lockstep: the run
stopped; realtime: it tripped during the completed run), 7 a foreign publisher on an input
(lockstep), 8 the vane ran onto an end stop, 9 no valve command ever reached the plant (the
run completed; one line ``run ended non-zero: ...`` says why: ros.watchdog.run_end_status),
11 a second graph's plant announced itself on the domain (ros.startup), 128 + signal number
when SIGINT/SIGTERM stopped an unfinished run.
"""
from __future__ import annotations

import collections
import math
import os
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String

from ..ros import cdr, contract, messages, node_reports
from ..model.rig import RUN_MODES
from ..model.parameters import PlantParameters
from ..model.plant import ActuatorFaults, EhraPlant
from ..ros.announcement import Announcer
from ..ros.graph_io import UNKNOWN_NODE_NAME, GraphIo, endpoint_node_name
from ..ros.publisher_identity import AVAILABLE as PUBLISHER_IDENTITY_AVAILABLE
from ..ros.publisher_identity import gid_text, make_sourced_subscription
from ..ros.life_cycle import request_shutdown, run_node, steady_clock
from ..ros.parameters import ParameterSpec, declare_dataclass, declare_parameters, declare_rig_parameters
from ..ros.qos import LATCHED_READER_QOS
from ..ros.startup import RUN_TOKEN_ENV, STARTUP_FAILED_EXIT_CODE, Sender, StartupGate, missing_subscribers
from ..ros.watchdog import (WATCHDOG_EXIT_CODE, WATCHDOG_STATUS_NAME, LockstepWatchdog, RealtimeWatchdog,
                            missing_inputs, run_end_status, silent_nodes, trip_report)

MODES = RUN_MODES

END_STOP_STATUS_NAME = 'ehra/plant/end_stop'
#: Samples whose publish time is kept for the command latency (realtime: a late command).
LATENCY_WINDOW = 1000
#: Wall time a run info sample waits for discovery to name its publisher's node [s].
RUN_INFO_NAMING_WAIT_S = 5.0


class Plant(Node):
    def __init__(self):
        super().__init__('plant')
        self.rig = declare_rig_parameters(self)
        settings = declare_parameters(self, [
            ParameterSpec('mode', 'lockstep', 'lockstep (deterministic) or realtime (wall clock, ZOH)'),
            ParameterSpec('real_time_factor', 1.0, 'realtime mode: sim seconds per wall second', 0.01, 100.0),
            ParameterSpec('startup_timeout_s', 30.0, 'wall time to wait for the other nodes [s]', 0.1, 3600.0),
            ParameterSpec('watchdog_wall_s', 2.0, 'lockstep: wall time without the command/faults of the '
                          'published sample before the valve is centred and the run stops [s]; 0 = off',
                          0.0, 3600.0),
            ParameterSpec('clock_period_s', 0.01, 'sim time between /clock messages [s] (rounded to whole control '
                          'periods; the samples carry their own stamps); 0 = every control period',
                          0.0, 10.0),
            ParameterSpec('watchdog_sim_s', 0.05, 'realtime: sim time without a valve command before 0 V is '
                          'applied [s]; 0 = off', 0.0, 3600.0),
            ParameterSpec('external_nodes', [''], 'roles played by a user\'s node (controller, fdi): named as '
                          'external in the start-up messages'),
        ])
        if settings['mode'] not in MODES:
            raise ValueError(f'parameter mode = {settings["mode"]!r}: allowed {", ".join(MODES)}')
        self.mode = settings['mode']
        params = declare_dataclass(self, PlantParameters)
        period = self.rig.control_period_s
        self.plant = EhraPlant(params, period)
        self.reference = self.rig.scenario.reference
        self.steps = round(self.rig.scenario.duration_s / period)
        self.exit_code = None
        self.lockstep_watchdog = LockstepWatchdog(settings['watchdog_wall_s'])
        self.realtime_watchdog = RealtimeWatchdog(settings['watchdog_sim_s'])
        self.watchdog_trips = 0
        self.first_trip_s = None
        self.commands_applied = 0       # valve commands of the graph's controller the plant used
        self.stale_commands = 0         # realtime: commands older than the watchdog bound, dropped
        self.first_end_stop_s = None
        self.complete = False
        self.io = GraphIo(self, self.rig, 'plant')
        self.io.mode = self.mode
        self.exit_report = self.exit_report_lines
        # Created before stepping so the recorder subscribes to it in time.
        self.diagnostics_pub = self.io.publisher(contract.DIAGNOSTICS)
        self.clock_pub = self.io.publishers[contract.CLOCK]
        self.raw_pubs = [self.io.publishers[name] for name in contract.RAW_SENSOR_TOPICS]
        self.reference_pub = self.io.publishers[contract.REFERENCE]
        self.clock = Clock()
        self.clock_every = max(1, round(settings['clock_period_s'] / period))
        self.displacement_m3_rad = params.displacement_m3_rad
        # Lockstep: the command and the actuator faults of the published sample, by stamp.
        self.inputs = messages.StepAssembler(('command', 'faults'))
        self.faults_codec = messages.LayoutCodec(contract.ACTUATOR_FAULTS)
        self.latest_command_V = 0.0
        self.latest_command_stamp = -1
        self.latest_faults = ActuatorFaults()
        self.latest_faults_stamp = -1
        self.sent_wall_s = collections.OrderedDict()   # sample stamp -> perf_counter at publish
        self.command_latencies_s = []
        self.unanswerable: dict[str, int] = {}   # topic -> inputs not answering the current sample
        self.io.subscribe(contract.VALVE_COMMAND, self.on_command)
        self.io.subscribe(contract.ACTUATOR_FAULTS, self.on_actuator_faults)

        self.startup = StartupGate([n for n in settings['external_nodes'] if n], period, self.rig.recording,
                                   time.monotonic() + settings['startup_timeout_s'],
                                   token=os.environ.get(RUN_TOKEN_ENV, ''), recorder_announces=True)
        # Run info with each sample's publisher (node and GID): the start-up counts the rig's own only.
        self.pending_run_info: list[tuple[float, bytes, bytes]] = []
        if PUBLISHER_IDENTITY_AVAILABLE:
            self.run_info_subscription = make_sourced_subscription(self, String, contract.RUN_INFO,
                                                                   LATCHED_READER_QOS, self.on_run_info_sample)
            self.naming_timer = self.create_timer(0.02, self.name_pending_run_info, clock=steady_clock())
        else:
            self.create_subscription(String, contract.RUN_INFO, lambda msg: self.on_run_info(msg.data, None),
                                     LATCHED_READER_QOS)
        # Every node runs with use_sim_time (the plant included), so /clock is matched when
        # all of them and the recorder (its time source and its recording) subscribe to it.
        self.own_requirements = self.io.requirements()
        self.started = False
        self.start_timer = self.create_timer(0.02, self.try_start, clock=steady_clock())
        self.real_time_factor = settings['real_time_factor']
        self.announcer = Announcer(self, self.rig, [], {'plant': params, 'mode': self.mode,
                                                        'real_time_factor': self.real_time_factor,
                                                        'clock_period_s': self.clock_every * period})
        self.startup.instance = self.announcer.instance
        self.get_logger().info(f'plant ready: {self.mode}, T = {period} s, {self.steps} steps, '
                               f'scenario {self.rig.scenario.name}')

    # --- start-up -------------------------------------------------------------------
    def on_run_info_sample(self, raw: bytes, gid: bytes) -> None:
        self.pending_run_info.append((time.monotonic(), bytes(raw), bytes(gid)))
        self.name_pending_run_info()

    def name_pending_run_info(self) -> None:
        """Hand each run info sample to the start-up once discovery names its publisher's node
        (it delivers an endpoint before its node's name); one it never names within
        RUN_INFO_NAMING_WAIT_S is taken without a sender."""
        if not self.pending_run_info:
            return
        names = {bytes(i.endpoint_gid): endpoint_node_name(i)
                 for i in self.get_publishers_info_by_topic(contract.RUN_INFO) if i.node_name != UNKNOWN_NODE_NAME}
        waiting = []
        for received, raw, gid in self.pending_run_info:
            node = names.get(gid)
            if node is None and time.monotonic() - received < RUN_INFO_NAMING_WAIT_S:
                waiting.append((received, raw, gid))
                continue
            try:
                text = cdr.decode_string(raw)
            except cdr.CdrError:
                self.get_logger().warning(f'{contract.RUN_INFO}: a malformed message from '
                                          f'{node or "an unnamed node"} (gid {gid_text(gid)}) ignored')
                continue
            self.on_run_info(text, Sender(node, gid_text(gid)) if node is not None else None)
        self.pending_run_info = waiting

    def on_run_info(self, text: str, sender: Sender | None) -> None:
        """An announcement of the join protocol (ros.startup.StartupGate says what it means)."""
        log = self.get_logger()
        for event in self.startup.on_run_info(text, self.started, sender):
            if event.fail and self.exit_code is not None:
                continue
            # One call site per severity: rclpy's logger refuses a second severity from one line.
            if event.level == 'error':
                log.error(event.text)
            elif event.level == 'warning':
                log.warning(event.text)
            else:
                log.info(event.text)
            if event.fail:
                self.finish(event.code)

    def try_start(self) -> None:
        if self.started or self.exit_code is not None:
            return
        # Never open the gate on an announcement not yet attributed to its node: a foreign one
        # among them must refuse the start, not be ignored after it.
        self.name_pending_run_info()
        if self.pending_run_info or self.exit_code is not None:
            return
        unmatched = []
        aliases = self.startup.aliases()
        for pub, need in self.own_requirements:
            count = pub.get_subscription_count()
            present = [i.node_name for i in self.get_subscriptions_info_by_topic(pub.topic_name)]
            lacking = missing_subscribers(self.io.subscriber_nodes(pub.topic_name), present, aliases)
            if count < need or lacking:
                unmatched.append((pub.topic_name, count, need, lacking))
        state, line = self.startup.check(time.monotonic(), unmatched)
        if state == 'timeout':
            self.get_logger().error(line)
            self.finish(STARTUP_FAILED_EXIT_CODE)
        if state != 'start':
            return
        self.started = True
        self.start_timer.cancel()
        self.stepping_since = time.perf_counter()
        self.ready_cpu_s = time.process_time()  # start-up ends here (CPU after it: `ehra bench`)
        self.get_logger().info('all nodes ready: stepping')
        if self.mode == 'lockstep':
            self.publish_sample()
            if self.lockstep_watchdog.enabled:
                self.watchdog_timer = self.create_timer(self.lockstep_watchdog.poll_period_s,
                                                        self.check_lockstep_inputs, clock=steady_clock())
        else:
            period = self.rig.control_period_s / self.real_time_factor
            self.publish_sample()
            self.step_timer = self.create_timer(period, self.realtime_step, clock=steady_clock())

    # --- stepping -------------------------------------------------------------------
    def publish_sample(self) -> None:
        """Sample k: the raw readings first (the step's critical path), then /clock and the
        reference, all stamped with the sample time."""
        sample = self.plant.sample()
        t = sample.time_s
        running = self.plant.step_index < self.steps
        stamp = messages.stamp_ns(t)
        if running:
            self.sent_wall_s[stamp] = time.perf_counter()
            if len(self.sent_wall_s) > LATENCY_WINDOW:
                self.sent_wall_s.popitem(last=False)
            for publisher, raw in zip(self.raw_pubs, messages.encode_readings(sample, self.displacement_m3_rad)):
                publisher.publish(raw)
        if not running or self.plant.step_index % self.clock_every == 0:  # and always the last one
            self.clock.clock.sec, self.clock.clock.nanosec = divmod(stamp, 1_000_000_000)
            self.clock_pub.publish(self.clock)
        if running:
            reference = self.reference(t)
            self.reference_pub.publish(messages.encode_joint_position(t, reference[0], reference[1]))
            self.lockstep_watchdog.sample_published(time.monotonic())

    def answers_current_sample(self, name: str, stamp: int) -> bool:
        """An input must answer the sample the plant published last: in lockstep stamped with
        exactly it, in realtime with it or an earlier one (a command cannot answer a sample
        not yet sent).  Anything else (a foreign or replayed stamp) is dropped and counted, so
        extra samples can never queue inputs for later steps."""
        current = messages.stamp_ns(self.plant.time_s)
        if stamp == current if self.mode == 'lockstep' else stamp <= current:
            return True
        self.io.count(self.unanswerable, name, f'input stamped {stamp} ns while the current sample is {current} ns: '
                                               'dropped')
        return False

    def on_command(self, raw: bytes) -> None:
        stamp, command_V = messages.decode_command(raw)
        if not self.answers_current_sample(contract.VALVE_COMMAND, stamp):
            return
        if not (math.isfinite(command_V) and abs(command_V) <= self.plant.params.valve_saturation_V):
            # A failed read-out of the command: the valve is centred for this step, as the
            # watchdog does, never driven by a value no controller of this rig sends.
            self.io.count(self.io.implausible, contract.VALVE_COMMAND, f'command {command_V!r} V (not finite or '
                          f'beyond +-{self.plant.params.valve_saturation_V:g} V): 0 V applied')
            command_V = 0.0
        sent = self.sent_wall_s.pop(stamp, None)
        if sent is not None:
            self.command_latencies_s.append(time.perf_counter() - sent)
        if self.mode == 'lockstep':
            self.lockstep_input('command', stamp, command_V)
        elif self.realtime_watchdog.is_stale(stamp * 1e-9, self.plant.time_s):
            self.stale_commands += 1
            self.io.count(self.unanswerable, contract.VALVE_COMMAND, f'command stamped {stamp} ns, older than the '
                          f'watchdog bound ({self.realtime_watchdog.sim_s:g} s) at t = {self.plant.time_s:.6g} s: '
                          'stale, dropped')
        elif stamp > self.latest_command_stamp:
            self.latest_command_V, self.latest_command_stamp = command_V, stamp
            self.commands_applied += 1
            self.realtime_watchdog.command_received(self.plant.time_s)

    def on_actuator_faults(self, raw: bytes) -> None:
        time_s, leakage, viscous, coulomb = self.faults_codec.decode(raw)
        stamp = messages.stamp_ns(time_s) if math.isfinite(time_s) and abs(time_s) < 1e9 else -1
        if not self.answers_current_sample(contract.ACTUATOR_FAULTS, stamp):
            return
        faults = ActuatorFaults(leakage, viscous, coulomb)
        if not (all(map(math.isfinite, faults)) and leakage >= 0.0):
            # A failed read-out of the fault channel: the faults of the last good message hold.
            self.io.count(self.io.implausible, contract.ACTUATOR_FAULTS, f'actuator faults {tuple(faults)} not '
                          'finite or negative leakage: the last good ones held')
            faults = self.latest_faults
        if self.mode == 'lockstep':
            self.lockstep_input('faults', stamp, faults)
        elif stamp > self.latest_faults_stamp:
            self.latest_faults, self.latest_faults_stamp = faults, stamp

    def lockstep_input(self, part: str, stamp: int, value) -> None:
        """Advance once the command and the faults stamped with the published sample are in."""
        if self.exit_code is not None:
            return
        done = self.inputs.add(part, stamp, value)
        if done is None:
            return
        stamp, inputs = done
        expected = messages.stamp_ns(self.plant.time_s)
        if stamp != expected:
            self.get_logger().warning(f'inputs stamped t = {stamp * 1e-9:.9g} s while waiting for '
                                      f't = {expected * 1e-9:.9g} s: not used')
            return
        self.latest_faults = inputs['faults']
        self.commands_applied += 1
        self.step(inputs['command'], inputs['faults'])

    def realtime_step(self) -> None:
        if self.exit_code is not None:
            return
        state, silence_s = self.realtime_watchdog.check(self.plant.time_s)
        if state == 'trip':
            self.trip_watchdog(f'{silence_s:.4g} s sim time', ['valve command'])
        elif state == 'resumed':
            self.get_logger().warning(f'watchdog: valve commands resumed at t = {self.plant.time_s:.6g} s')
            self.publish_diagnostic(DiagnosticStatus.OK, 'valve commands resumed', {
                'sample_time_s': repr(self.plant.time_s), 'mode': self.mode})
        # The valve is centred while the command stream is silent.
        command_V = 0.0 if self.realtime_watchdog.tripped else self.latest_command_V
        self.step(command_V, self.latest_faults)

    # --- watchdog -------------------------------------------------------------------
    def check_lockstep_inputs(self) -> None:
        if self.exit_code is not None:
            return
        silence_s = self.lockstep_watchdog.silence_s(time.monotonic())
        if silence_s is None:
            return
        received = self.inputs.pending.get(messages.stamp_ns(self.plant.time_s), {})
        self.trip_watchdog(f'{silence_s:.3f} s wall time', missing_inputs(received))
        self.finish(WATCHDOG_EXIT_CODE)

    def trip_watchdog(self, silence: str, missing: list[str]) -> None:
        """Centre the valve, log and publish the ERROR diagnostic."""
        self.watchdog_trips += 1
        if self.first_trip_s is None:
            self.first_trip_s = self.plant.time_s
        self.latest_command_V = 0.0
        gone, direct = silent_nodes(missing, self.count_publishers)
        message, values = trip_report(silence, missing, gone, direct, self.plant.time_s, self.mode)
        self.get_logger().error(message)
        self.publish_diagnostic(DiagnosticStatus.ERROR, message, values)

    def report_end_stop(self) -> None:
        """WARN on /diagnostics when the vane runs onto an end stop, OK when it leaves it."""
        side = self.plant.at_end_stop
        stop_deg = math.degrees(self.plant.params.end_stop_angle_rad)
        t = self.plant.time_s
        if side:
            message = f'vane on its {"+" if side > 0 else "-"}{stop_deg:.4g} deg end stop at t = {t:.6g} s'
            self.get_logger().warning(message)
            if self.first_end_stop_s is None:
                self.first_end_stop_s = t
        else:
            message = f'vane off its end stop at t = {t:.6g} s'
        self.publish_diagnostic(DiagnosticStatus.WARN if side else DiagnosticStatus.OK, message, {
            'sample_time_s': repr(t), 'end_stop': str(side), 'end_stop_angle_rad': repr(self.plant.params.end_stop_angle_rad),
            'contacts': str(self.plant.end_stop_contacts)}, name=END_STOP_STATUS_NAME)

    def exit_report_lines(self) -> list[str]:
        """GraphIo's drops, the inputs that answered no current sample, the end-stop contacts."""
        lines = self.io.exit_report()
        lines += [f'{name}: {count} input(s) not answering the current sample dropped'
                  for name, count in self.unanswerable.items()]
        if self.plant.end_stop_contacts:
            lines.append(f'the vane ran onto an end stop {self.plant.end_stop_contacts} time(s) '
                         f'(+-{math.degrees(self.plant.params.end_stop_angle_rad):.4g} deg)')
        return lines

    def publish_diagnostic(self, level, message: str, values: dict, name: str = WATCHDOG_STATUS_NAME) -> None:
        status = DiagnosticStatus(level=level, name=name, message=message, hardware_id='ehra_plant',
                                  values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])
        array = DiagnosticArray(status=[status])
        array.header.stamp.sec, array.header.stamp.nanosec = contract.seconds_to_stamp(self.plant.time_s)
        array.header.frame_id = contract.FRAME_ID
        self.diagnostics_pub.publish(array)

    def step(self, command_V: float, faults: ActuatorFaults) -> None:
        on_stop = self.plant.at_end_stop
        self.plant.advance(command_V, faults)
        if self.plant.at_end_stop != on_stop:
            self.report_end_stop()
        self.publish_sample()
        if self.plant.step_index >= self.steps:
            self.complete = True
            self.lockstep_watchdog.run_ended()
            wall = time.perf_counter() - self.stepping_since
            self.get_logger().info(node_reports.run_complete_line(self.steps, self.plant.time_s, wall))
            latency = messages.LatencyStats.of(self.command_latencies_s)
            if latency.count:
                self.get_logger().info(
                    f'command latency over {latency.count} samples: median {latency.median_s * 1e6:.0f} us, '
                    f'p99 {latency.p99_s * 1e6:.0f} us, max {latency.max_s * 1e6:.0f} us')
            # The same figures into the bag (the recorder is still subscribed: it waits for us to leave).
            self.publish_diagnostic(DiagnosticStatus.OK, f'run complete: {self.steps} steps in {wall:.3f} s wall', {
                'steps': self.steps, 'wall_s': f'{wall:.6f}', 'real_time_factor': f'{self.plant.time_s / wall:.6g}',
                'mode': self.mode, 'command_latency_count': latency.count,
                'command_latency_median_us': f'{latency.median_s * 1e6:.1f}',
                'command_latency_p99_us': f'{latency.p99_s * 1e6:.1f}',
                'command_latency_max_us': f'{latency.max_s * 1e6:.1f}'}, name=contract.RUN_SUMMARY_STATUS)
            if self.watchdog_trips:
                self.get_logger().warning(node_reports.watchdog_trips_line(self.watchdog_trips))
            code, line = run_end_status(self.steps, self.commands_applied, self.watchdog_trips, self.first_trip_s,
                                        self.plant.end_stop_contacts, self.first_end_stop_s,
                                        math.degrees(self.plant.params.end_stop_angle_rad), self.stale_commands)
            if code:
                self.get_logger().error(line)
            self.finish(code)

    def finish(self, code: int) -> None:
        self.exit_code = code
        request_shutdown(self, code)

    def finalize(self) -> None:
        """A signal that stopped an unfinished run makes the exit status 128 + signal number."""
        signum = getattr(self, 'stop_signal', None)
        if signum is not None and not self.complete and self.exit_code is None:
            self.exit_code = 128 + int(signum)
            self.get_logger().warning(f'stopped by signal {int(signum)} at t = {self.plant.time_s:.6g} s '
                                      f'({self.plant.step_index} of {self.steps} steps): run incomplete')


def main(args=None):
    sys.exit(run_node(Plant, args))


if __name__ == '__main__':
    main()
