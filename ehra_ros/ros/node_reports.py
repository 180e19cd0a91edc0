"""The lines a node writes to its log that tools read back (`ehra bench`): one home for their
format and their parser, so the two cannot drift apart.  No ROS import.

* Every node, at exit (life_cycle.run_node): ``[<node>] peak RSS <MiB> MiB, CPU <s> s`` and,
  for a node that marked the end of its start-up, `` (<s> s after start-up)``.
* The plant, when a run completes: ``run complete: <steps> steps, t = <s> s in <s> s wall
  (<us> us/step, real-time factor <x>)`` and, if its watchdog tripped, ``watchdog tripped <n>
  time(s) during the run``.
* A controller or FDI that took input samples but used none of them (every one dropped: a
  foreign publisher it could not tell from the graph's own, malformed, off the grid):
  ``dropped every one of its <n> input sample(s) ...`` (:func:`every_sample_dropped_line`),
  and it exits with DROPPED_EVERY_SAMPLE_EXIT_CODE.
"""
from __future__ import annotations

import re
from typing import NamedTuple


class ResourceUsage(NamedTuple):
    peak_rss_MiB: float
    cpu_s: float
    cpu_after_startup_s: float | None   # None: the node did not mark the end of its start-up


class RunPace(NamedTuple):
    steps: int
    wall_s: float
    us_per_step: float


def resource_line(node: str, peak_rss_MiB: float, cpu_s: float, cpu_after_startup_s: float | None) -> str:
    after = '' if cpu_after_startup_s is None else f' ({cpu_after_startup_s:.3f} s after start-up)'
    return f'[{node}] peak RSS {peak_rss_MiB:.1f} MiB, CPU {cpu_s:.3f} s{after}'


_RESOURCE = re.compile(r'^\[(\w+)\] peak RSS ([\d.]+) MiB, CPU ([\d.]+) s(?: \(([\d.]+) s after start-up\))?$', re.M)


def parse_resource_lines(text: str) -> dict[str, ResourceUsage]:
    """node name -> its exit resource line's figures, for every such line in ``text``."""
    return {m.group(1): ResourceUsage(float(m.group(2)), float(m.group(3)),
                                      None if m.group(4) is None else float(m.group(4)))
            for m in _RESOURCE.finditer(text)}


def run_complete_line(steps: int, sim_time_s: float, wall_s: float) -> str:
    return (f'run complete: {steps} steps, t = {sim_time_s:.6g} s in {wall_s:.3f} s wall '
            f'({wall_s / steps * 1e6:.1f} us/step, real-time factor {sim_time_s / wall_s:.2f})')


_RUN_COMPLETE = re.compile(r'run complete: (\d+) steps, t = [\d.e+-]+ s in ([\d.]+) s wall \(([\d.]+) us/step')


def parse_run_complete(text: str) -> RunPace | None:
    match = _RUN_COMPLETE.search(text)
    return None if match is None else RunPace(int(match.group(1)), float(match.group(2)), float(match.group(3)))


def watchdog_trips_line(trips: int) -> str:
    return f'watchdog tripped {trips} time(s) during the run'


_WATCHDOG_TRIPS = re.compile(r'watchdog tripped (\d+) time')


def parse_watchdog_trips(text: str) -> int:
    """The trips the plant reported (0 when it reported none)."""
    match = _WATCHDOG_TRIPS.search(text)
    return int(match.group(1)) if match else 0


#: Exit status of a controller or FDI that dropped every input sample of the run.
DROPPED_EVERY_SAMPLE_EXIT_CODE = 10


def every_sample_dropped_line(received: dict[str, int], steps_computed: int, dropped: dict[str, int]) -> str | None:
    """The line of a node that received input samples (topic -> count) but computed no step
    from them, naming what it dropped (reason -> count); None when it computed one or got none."""
    total = sum(received.values())
    if steps_computed or not total:
        return None
    why = ', '.join(f'{reason}: {count}' for reason, count in dropped.items() if count) or 'none complete'
    return (f'dropped every one of its {total} input sample(s) ({why}): it computed no step and sent nothing '
            f'for the whole run')


def report_every_sample_dropped(node) -> None:
    """At a controller's or FDI's exit (``node.io``: its GraphIo, ``node.steps_computed``):
    the line of :func:`every_sample_dropped_line` as an error, and the exit status, if it holds."""
    line = node.io.every_sample_dropped(node.steps_computed)
    if line is not None:
        node.get_logger().error(line)
        if not getattr(node, 'exit_code', 0):
            node.exit_code = DROPPED_EVERY_SAMPLE_EXIT_CODE
