"""Smoke test of the MPC benchmark: a tiny grid runs, the report and the plot are written."""

from __future__ import annotations

from dataclasses import replace

from koopman_nav.bench import mpc as bench
from koopman_nav.mpc import BACKENDS
import pytest

# The MPC benchmark on a tiny grid, in the test process.
pytestmark = pytest.mark.integration

TINY = replace(bench.QUICK, horizons=(5,), obstacle_counts=(0, 2), steps=4, weight_episodes=1,
               weight_steps=6, target_horizon=5, target_obstacles=2, target_episodes=1,
               target_repeats=2, load_processes=1)


def test_tiny_benchmark_reports_every_backend_and_targets(tmp_path):
    grid = bench.run_grid(TINY)
    assert set(grid) == {(5, 0), (5, 2)}
    for timing in grid.values():
        assert set(timing) == set(BACKENDS)
        assert all(t.plan_s.shape == (TINY.steps,) and t.fallbacks == 0
                   for t in timing.values())
    episodes = bench.target_episodes(TINY)
    targets = bench.run_targets(TINY, episodes)
    assert all(t.plan_s.shape == (TINY.target_repeats * TINY.steps,) for t in targets.values())
    loads = bench.load_check(TINY, episodes, targets)
    assert set(loads) == set(BACKENDS)
    weights = bench.weight_study(TINY)
    assert [row['variant'] for row in weights] == [name for name, _ in bench.WEIGHT_VARIANTS]
    report = bench.render_report(TINY, grid, weights, True, targets, loads)
    assert '## Targets (H = 5, M = 2)' in report and '## Under load' in report
    assert report.count('PASS') + report.count('MISS') == 5
    bench.plot_scaling(TINY, grid, tmp_path / 'scaling.png')
    assert (tmp_path / 'scaling.png').stat().st_size > 0


def test_the_default_backend_gives_the_same_commands_under_load():
    """
    Check that the default backend gives bit-identical commands under load.

    Iteration-limited, no wall clock: a replay with the machine loaded gives the same commands
    (the replay also repeats the idle one exactly).
    """
    episodes = bench.target_episodes(TINY)
    idle = bench.run_targets(TINY, episodes)
    default = TINY.backends[0]
    steps = TINY.steps
    assert (idle[default].commands[:steps] == idle[default].commands[steps:]).all()
    assert bench.load_check(TINY, episodes, idle)[default].identical


def test_episodes_are_seeded():
    first = bench.make_episodes(TINY, 5, 2, 1)[0]
    second = bench.make_episodes(TINY, 5, 2, 1)[0]
    for (state_a, obstacles_a), (state_b, obstacles_b) in zip(first.instances, second.instances):
        assert (state_a == state_b).all()
        assert all((a.positions == b.positions).all() for a, b in zip(obstacles_a, obstacles_b))
