"""`ehra bench --plugins`: what a plugin controller costs in the sweep (docs/your_algorithm.md).

Three CPU times of this process (time.process_time, the best of ``repeat``), all on the same
random scenarios of the same duration:
  - one in-process run (sim.runner.run, what `ehra sim` does) of the example's FeedForwardPid;
  - sweep lanes (sim.sweep.vectorised.run_lanes) of our pidc, of the example's law on arrays
    (FeedForwardPid, ``accepts_arrays``) and of the same law one instance per lane
    (ScalarFeedForwardPid), each alone, per lane.
A lane includes the vectorised plant, fault injector and NUIO around the controller.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[2] / 'examples' / 'my_pid_controller'
ARRAY_PLUGIN = 'my_pid_controller.plugins:FeedForwardPid'
SCALAR_PLUGIN = 'my_pid_controller.plugins:ScalarFeedForwardPid'
OURS = 'pidc'
README_START, README_END = '<!-- plugin-cost:start -->', '<!-- plugin-cost:end -->'


def _best_cpu_s(work, repeat: int) -> float:
    best = float('inf')
    for _ in range(repeat):
        start = time.process_time()
        work()
        best = min(best, time.process_time() - start)
    return best


def measure(scenarios: int = 200, duration_s: float = 1.0, repeat: int = 2, seed: int = 1) -> dict:
    """The CPU seconds of the module doc, and their ratios."""
    from ..model.config import load_rig_config
    from ..model.nuio_design import cached_design
    from ..sim.runner import run
    from ..sim.sweep.scenarios import generate_scenarios
    from ..sim.sweep.vectorised import run_lanes

    if str(EXAMPLE) not in sys.path:
        sys.path.insert(0, str(EXAMPLE))
    base = load_rig_config()
    design = cached_design(base.nuio_design)
    drawn = generate_scenarios(seed, range(scenarios), duration_s, base)
    lane_s = {name: _best_cpu_s(lambda name=name: run_lanes(drawn, (name,), base, design), repeat) / scenarios
              for name in (OURS, ARRAY_PLUGIN, SCALAR_PLUGIN)}
    one_run_s = _best_cpu_s(lambda: run(drawn[0].rig_config(ARRAY_PLUGIN, base)), repeat)
    return {'scenarios': scenarios, 'duration_s': duration_s, 'repeat': repeat,
            'one_sim_run_cpu_s': one_run_s, 'lane_cpu_s': lane_s,
            'array_plugin_over_ours': lane_s[ARRAY_PLUGIN] / lane_s[OURS],
            'scalar_plugin_lane_over_one_sim_run': lane_s[SCALAR_PLUGIN] / one_run_s}


def markdown(result: dict) -> str:
    lanes = result['lane_cpu_s']
    return '\n'.join([
        f'{result["scenarios"]} random scenarios x {result["duration_s"]:g} s at 1 ms, one process, best of '
        f'{result["repeat"]} (`ehra bench --plugins`):',
        '',
        '| what | CPU per lane [ms] | ratio |',
        '|---|---|---|',
        f'| our `pidc`, vectorised lanes | {1e3 * lanes[OURS]:.2f} | 1 |',
        f'| the plugin on arrays (`accepts_arrays`) | {1e3 * lanes[ARRAY_PLUGIN]:.2f} | '
        f'{result["array_plugin_over_ours"]:.2f} x ours |',
        f'| the plugin, one instance per lane | {1e3 * lanes[SCALAR_PLUGIN]:.2f} | '
        f'{result["scalar_plugin_lane_over_one_sim_run"]:.2f} x one `ehra sim` run |',
        f'| one `ehra sim` run of the plugin (in-process runner) | {1e3 * result["one_sim_run_cpu_s"]:.2f} | |',
    ])
