"""Helpers shared by several test modules (import as `from helpers import ...`)."""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from ehra_ros.model.parameters import DEG


def closed_form_sensor_fault(spec, t):
    """Solution of f' = -k f + a + b sin(w t), f(t0) = 0 [rad], for a time or an array of times.

    For k > 0: particular solution f_p = a/k + b (k sin wt - w cos wt) / (k^2 + w^2), and
    f = f_p(t) - f_p(t0) exp(-k (t - t0)).  For k = 0: f = a (t - t0) + b (cos w t0 - cos w t) / w.
    """
    t = np.asarray(t, dtype=float)
    t0, k = spec.onset_s, spec.decay_rate_per_s
    a, b = spec.zeta_offset_deg_s * DEG, spec.zeta_amplitude_deg_s * DEG
    w = 2.0 * math.pi * spec.zeta_frequency_hz
    if k == 0.0:
        value = a * (t - t0) + b * (math.cos(w * t0) - np.cos(w * t)) / w
    else:
        def particular(s):
            return a / k + b * (k * np.sin(w * s) - w * np.cos(w * s)) / (k * k + w * w)

        value = particular(t) - particular(t0) * np.exp(-k * (t - t0))
    result = np.where(t > t0, value, 0.0)
    return float(result) if result.ndim == 0 else result


def processes_on_domain(domain_id: int) -> list[int]:
    """PIDs of processes whose environment holds ROS_DOMAIN_ID=<domain_id> (orphan check)."""
    from ehra_ros.ros.dds_env import processes_by_domain_id

    return processes_by_domain_id().get(domain_id, [])


def wait_for_output_line(stream, text: str, timeout_s: float) -> bool:
    """True once a line of ``stream`` (a child's stdout) contains ``text``; False at EOF or after
    ``timeout_s``.  Reads on a daemon thread: a child that prints nothing cannot hang the test."""
    import queue
    import threading

    lines: queue.Queue = queue.Queue()

    def read() -> None:
        for line in stream:
            lines.put(line)
        lines.put(None)                         # EOF

    threading.Thread(target=read, daemon=True).start()
    deadline = time.monotonic() + timeout_s
    while (remaining := deadline - time.monotonic()) > 0:
        try:
            line = lines.get(timeout=remaining)
        except queue.Empty:
            return False
        if line is None:
            return False
        if text in line:
            return True
    return False


def assert_no_orphans(domain_id: int, timeout_s: float = 5.0) -> None:
    """No process is left on ``domain_id`` (polled: exiting processes get ``timeout_s``)."""
    deadline = time.monotonic() + timeout_s
    while processes_on_domain(domain_id) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = processes_on_domain(domain_id)
    assert left == [], f'processes left on domain {domain_id}: {[_describe_process(pid) for pid in left]}'


def _describe_process(pid: int) -> str:
    """'pid (parent ppid, state S): command line' of a live process, for a failure message."""
    try:
        stat = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
        command = Path(f'/proc/{pid}/cmdline').read_bytes().replace(b'\0', b' ').decode(errors='replace').strip()
    except (OSError, IndexError):
        return f'{pid} (gone)'
    return f'{pid} (parent {stat[1]}, state {stat[0]}): {command[:200]}'


def spin_until(executor, condition, timeout_s=20.0):
    """Spin ``executor`` until ``condition()`` holds or ``timeout_s`` passes; its last value."""

    deadline = time.monotonic() + timeout_s
    while not condition() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    return condition()


class FaultInjectorProbe:
    """A fault_injector node process (case 1, no recording) and a probe node talking to it.

    ``sample(values)`` publishes one raw sample and returns the measured one it produces;
    ``set_parameters(**values)`` calls its set_parameters service (as `ros2 param set`).
    Use as a context manager; it stops both on exit.
    """

    def __init__(self, ros_domain_id: int):
        import subprocess
        import sys

        import rclpy
        from rcl_interfaces.srv import SetParameters
        from rclpy.executors import SingleThreadedExecutor
        from ehra_ros.ros import contract, messages
        from ehra_ros.ros.qos import STEP_QOS
        from ehra_ros.ros.messages import import_message_class

        config = Path(__file__).resolve().parents[1] / 'config'
        self.process = subprocess.Popen(
            [sys.executable, '-m', 'ehra_ros.nodes.fault_injector_node', '--ros-args', '--params-file',
             str(config / 'rig.yaml'), '-p', 'scenario:=case1', '-p', 'recording:=false'],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        self.rclpy, self.context = rclpy, rclpy.Context()
        rclpy.init(context=self.context, domain_id=ros_domain_id)
        self.node = rclpy.create_node('fault_injector_probe', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._messages = messages
        self.raw_pubs = [self.node.create_publisher(import_message_class(contract.topic(name).msgtype), name, STEP_QOS)
                         for name in contract.RAW_SENSOR_TOPICS]
        self.raw_pub = self.raw_pubs[0]
        self.measured = []
        assembler = messages.StepAssembler(messages.READING_PARTS)

        def on_reading(part):
            def on_raw(raw):
                done = assembler.add(part, *messages.decode_reading_part(part, raw)[:2])
                if done is not None:
                    self.measured.append(list(messages.sample_of(done[0] * 1e-9, done[1])))
            return on_raw

        for part, name in zip(messages.READING_PARTS, contract.MEASURED_SENSOR_TOPICS):
            self.node.create_subscription(import_message_class(contract.topic(name).msgtype), name, on_reading(part),
                                          STEP_QOS, raw=True)
        self.client = self.node.create_client(SetParameters, '/fault_injector/set_parameters')
        self._request = SetParameters.Request

    def __enter__(self):
        from ehra_ros.ros import contract

        # both directions discovered: its reader of our raw samples, our reader of its output
        if not spin_until(self.executor, lambda: self.client.service_is_ready()
                          and all(p.get_subscription_count() > 0 for p in self.raw_pubs)
                          and all(self.node.count_publishers(t) > 0 for t in contract.MEASURED_SENSOR_TOPICS)):
            self.__exit__()
            raise AssertionError('fault_injector did not come up')
        return self

    def __exit__(self, *exc_info):
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.context)
        self.process.terminate()
        self.process.wait(timeout=20)

    def set_parameters(self, **values):
        from rclpy.parameter import Parameter

        request = self._request(parameters=[Parameter(name, value=value).to_parameter_msg()
                                            for name, value in values.items()])
        future = self.client.call_async(request)
        assert spin_until(self.executor, future.done)
        return future.result().results

    def sample(self, values) -> list:
        from ehra_ros.model.parameters import PlantParameters
        from ehra_ros.model.plant import SensorSample

        count = len(self.measured)
        readings = self._messages.encode_readings(SensorSample(*values), PlantParameters().displacement_m3_rad)
        for publisher, raw in zip(self.raw_pubs, readings):
            publisher.publish(raw)
        assert spin_until(self.executor, lambda: len(self.measured) > count)
        return self.measured[-1]


def delayed_config_with_scenario(tmp_path: Path, root: Path, base_case: str, name: str, **updates) -> tuple:
    """A copy of ``root``/config with a one-period computation delay and the scenario ``base_case``
    with ``updates`` (None removes a section) as ``name``; returns (config dir, scenario file)."""
    import shutil

    import yaml

    config_dir = tmp_path / 'config'
    shutil.copytree(root / 'config', config_dir)
    controller_file = config_dir / 'controller.yaml'
    controller_file.write_text(controller_file.read_text().replace('computation_delay_steps: 0',
                                                                   'computation_delay_steps: 1'))
    scenario = yaml.safe_load((config_dir / 'scenarios' / f'{base_case}.yaml').read_text())
    scenario.update(name=name, **updates)
    scenario = {k: v for k, v in scenario.items() if v is not None}
    scenario_file = config_dir / 'scenarios' / f'{name}.yaml'
    scenario_file.write_text(yaml.safe_dump(scenario))
    return config_dir, scenario_file


def run_rig_on_scenario_file(scenario_file: Path, controller: str, config_dir: Path, bag: Path):
    """scripts/run_rig.sh (lockstep) on ``scenario_file`` with the parameter files of
    ``config_dir``, on a free loopback domain; its CompletedProcess (text output)."""
    import subprocess

    from ehra_ros.ros.dds_env import localhost_ros_env, pick_free_domain_id

    run_rig = Path(__file__).resolve().parents[1] / 'scripts' / 'run_rig.sh'
    return subprocess.run(['bash', str(run_rig), '--scenario', str(scenario_file), '--controller', controller,
                           '--config', str(config_dir), '--bag', str(bag)],
                          env=localhost_ros_env(pick_free_domain_id()), capture_output=True, text=True, timeout=300)
