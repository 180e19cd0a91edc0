"""Bare rclpy N-process ring benchmark: the cost of one lockstep "hop" chain.

Process ``i`` subscribes ``/ehra_bench/ring_i`` (std_msgs/Float64) and
republishes every message to ``/ehra_bench/ring_{(i+1) mod N}``. Process 0
injects message k, waits for it to come back around the ring, injects k+1,
... and times the round trips. One *cycle* = one message through all N
processes = N DDS hops + N Python callbacks, like one simulation step of the
plant -> sensors -> fdi -> controller -> plant loop.

Usage::

    python -m ehra_ros.bench.ring [--n-procs 4] [--cycles 5000] [--executor events|default]

prints one JSON object; ``run_ring()`` does the same from Python. Each process
spins the way :func:`ehra_ros.ros.life_cycle.run_node` does (a ``spin_once``
loop with a timeout). Plain ``EventsExecutor.spin()`` /
``spin_until_future_complete()`` are not used: with rclpy 7.1.6 they do not
return once their stop condition is met (measured: they busy-loop).

The caller's ``ROS_DOMAIN_ID`` is used if set (else a free one is picked);
``ROS_AUTOMATIC_DISCOVERY_RANGE`` is always LOCALHOST.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from typing import Optional

from ehra_ros.ros.dds_env import localhost_ros_env

TOPIC_PREFIX = '/ehra_bench/ring_'
#: Value sent around the ring to make every worker exit.
STOP_VALUE = -1.0
#: Process 0 re-injects the current message if nothing came back for this long
#: (only matters before every link of the ring has been discovered).
RESEND_AFTER_S = 0.5


def _worker(index: int, n_procs: int, cycles: int, warmup: int, block: int, executor_kind: str,
            timeout_s: float) -> int:
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from std_msgs.msg import Float64

    from ehra_ros.ros.life_cycle import make_executor
    from ehra_ros.ros.qos import STEP_QOS

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(f'ring_{index}')
    executor = make_executor(executor_kind)
    executor.add_node(node)
    publisher = node.create_publisher(Float64, f'{TOPIC_PREFIX}{(index + 1) % n_procs}', STEP_QOS)
    # cpu: process CPU time [s] when the timed cycles begin (after the warm-up) and end.
    state = {'done': False, 'next': 0, 'stamps': [], 'last_send': time.monotonic(), 'forwarded': 0,
             'cpu': [None, None]}
    outgoing = Float64()
    total = warmup + cycles

    def send(value: float) -> None:
        outgoing.data = value
        publisher.publish(outgoing)
        state['last_send'] = time.monotonic()

    if index == 0:
        def on_message(msg: Float64) -> None:
            if msg.data == STOP_VALUE:
                state['done'] = True
                return
            if int(msg.data) != state['next']:
                return  # duplicate from a resend during discovery
            state['stamps'].append(time.perf_counter())
            state['next'] += 1
            _mark_cpu(state, state['next'] - 1, warmup, total)
            if state['next'] > total:
                send(STOP_VALUE)
            else:
                send(float(state['next']))

        def resend_if_stalled() -> None:
            if state['next'] <= total and time.monotonic() - state['last_send'] > RESEND_AFTER_S:
                send(float(state['next']))
            elif state['next'] > total and time.monotonic() - state['last_send'] > RESEND_AFTER_S:
                state['done'] = True  # stop message lost? do not hang
        node.create_timer(RESEND_AFTER_S / 2, resend_if_stalled)
    else:
        def on_message(msg: Float64) -> None:
            publisher.publish(msg)
            if msg.data == STOP_VALUE:
                state['done'] = True
            elif int(msg.data) == state['forwarded']:
                _mark_cpu(state, state['forwarded'], warmup, total)
                state['forwarded'] += 1

    node.create_subscription(Float64, f'{TOPIC_PREFIX}{index}', on_message, STEP_QOS)
    if index == 0:
        send(0.0)

    deadline = time.monotonic() + timeout_s
    while not state['done'] and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.1)
    timed_out = not state['done']

    if index == 0:
        stamps = state['stamps'][warmup:]
        if timed_out or len(stamps) < 2:
            result = {'error': f'ring did not complete within {timeout_s} s',
                      'cycles_done': max(0, len(state['stamps']) - 1)}
        else:
            durations_us = [(b - a) * 1e6 for a, b in zip(stamps, stamps[1:])]
            blocks = [statistics.fmean(durations_us[i:i + block])
                      for i in range(0, len(durations_us) - block + 1, block)] or [
                          statistics.fmean(durations_us)]
            result = {
                'n_procs': n_procs, 'cycles': len(durations_us), 'warmup_cycles': warmup,
                'executor': type(executor).__name__,
                'us_per_cycle_median_of_blocks': statistics.median(blocks),
                'us_per_cycle_min_block': min(blocks),
                'us_per_cycle_max_block': max(blocks),
                'us_per_hop': statistics.median(blocks) / n_procs,
                'block_size': block,
            }
    else:
        result = {}
    if state['cpu'][1] is not None:
        result['worker_cpu_s'] = state['cpu'][1] - state['cpu'][0]
    print(json.dumps(result), flush=True)
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()
    return 1 if timed_out else 0


def _mark_cpu(state: dict, message_index: int, warmup: int, total: int) -> None:
    """Note the CPU time at the first timed message and at the last one."""
    if message_index == warmup:
        state['cpu'][0] = time.process_time()
    elif message_index == total:
        state['cpu'][1] = time.process_time()


def run_ring(n_procs: int = 4, cycles: int = 5000, executor: str = 'events', *,
             warmup: int = 500, block: int = 500,
             timeout_s: float = 120.0, domain_id: Optional[int] = None) -> dict:
    """Run the ring in ``n_procs`` subprocesses and return process 0's JSON result.

    Args:
        n_procs: processes in the ring (>= 2).
        cycles: timed round trips (after ``warmup`` untimed ones).
        executor: ``'events'`` or ``'default'`` (SingleThreadedExecutor).
        block: round trips per timing block; the result is the median block mean.
        timeout_s: wall-clock limit for every process.
        domain_id: ROS_DOMAIN_ID for the ring (default: caller's, else a free one).
    """
    if n_procs < 2:
        raise ValueError('n_procs must be >= 2')
    env = localhost_ros_env(domain_id)
    command = [sys.executable, '-m', 'ehra_ros.bench.ring', '--n-procs', str(n_procs),
               '--cycles', str(cycles), '--warmup', str(warmup), '--block', str(block),
               '--executor', executor, '--timeout', str(timeout_s)]
    # Start the forwarders first, process 0 (which starts injecting) last.
    workers = [subprocess.Popen(command + ['--worker', str(i)], env=env,
                                stdout=subprocess.PIPE, text=True)
               for i in range(n_procs - 1, 0, -1)]
    timer = subprocess.Popen(command + ['--worker', '0'], env=env, stdout=subprocess.PIPE,
                             text=True)
    try:
        output, _ = timer.communicate(timeout=timeout_s + 30)
        worker_outputs = []
        for worker in workers:
            try:
                worker_outputs.append(worker.communicate(timeout=10)[0])
            except subprocess.TimeoutExpired:
                pass  # process 0 has its result; a forwarder that missed the stop is killed below
    finally:
        for process in workers + [timer]:
            if process.poll() is None:
                process.kill()
                process.wait()
    lines = [line for line in output.splitlines() if line.startswith('{')]
    if not lines:
        return {'error': f'ring process 0 printed no result (exit code {timer.returncode})'}
    result = json.loads(lines[-1])
    result['ros_domain_id'] = int(env['ROS_DOMAIN_ID'])
    # CPU of every process over the timed cycles, summed: what one cycle costs the machine.
    cpu = [result.pop('worker_cpu_s', None)] + [json.loads(line).get('worker_cpu_s') for text in worker_outputs
                                                for line in text.splitlines() if line.startswith('{')]
    if 'cycles' in result and len(cpu) == n_procs and None not in cpu:
        result['cpu_us_per_cycle'] = sum(cpu) / cycles * 1e6
    return result


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--n-procs', type=int, default=4)
    parser.add_argument('--cycles', type=int, default=5000)
    parser.add_argument('--warmup', type=int, default=500)
    parser.add_argument('--block', type=int, default=500)
    parser.add_argument('--executor', choices=('events', 'default'), default='events')
    parser.add_argument('--timeout', type=float, default=120.0, help='wall-clock limit, s')
    parser.add_argument('--worker', type=int, default=None, help=argparse.SUPPRESS)
    options = parser.parse_args(argv)
    if options.worker is not None:
        return _worker(options.worker, options.n_procs, options.cycles, options.warmup,
                       options.block, options.executor, options.timeout)
    result = run_ring(options.n_procs, options.cycles, options.executor, warmup=options.warmup,
                      block=options.block, timeout_s=options.timeout)
    print(json.dumps(result))
    return 0 if 'error' not in result else 1


if __name__ == '__main__':
    sys.exit(main())
