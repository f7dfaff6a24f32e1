"""Smoke test of the MPC benchmark: a tiny grid runs, the report and the plot are written."""

from __future__ import annotations

from dataclasses import replace

from koopman_nav.bench import mpc as bench

TINY = replace(bench.QUICK, horizons=(5,), obstacle_counts=(0, 2), steps=4, weight_episodes=1,
               weight_steps=6, target_horizon=5, target_obstacles=2)


def test_tiny_benchmark_reports_both_backends_and_targets(tmp_path):
    grid = bench.run_grid(TINY)
    assert set(grid) == {(5, 0), (5, 2)}
    for timing in grid.values():
        assert set(timing) == {'osqp', 'cvxpy'}
        assert timing['osqp'].plan_s.shape == timing['cvxpy'].plan_s.shape == (TINY.steps,)
        assert timing['osqp'].fallbacks == timing['cvxpy'].fallbacks == 0
    weights = bench.weight_study(TINY)
    assert [row['variant'] for row in weights] == [name for name, _ in bench.WEIGHT_VARIANTS]
    report = bench.render_report(TINY, grid, weights, quick=True)
    assert '## Targets (H = 5, M = 2)' in report
    assert report.count('PASS') + report.count('MISS') == 4
    bench.plot_scaling(TINY, grid, tmp_path / 'scaling.png')
    assert (tmp_path / 'scaling.png').stat().st_size > 0


def test_episodes_are_seeded():
    first = bench.make_episodes(TINY, 5, 2, 1)[0]
    second = bench.make_episodes(TINY, 5, 2, 1)[0]
    for (state_a, obstacles_a), (state_b, obstacles_b) in zip(first.instances, second.instances):
        assert (state_a == state_b).all()
        assert all((a.positions == b.positions).all() for a, b in zip(obstacles_a, obstacles_b))
