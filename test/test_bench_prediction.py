"""Tests of the prediction benchmark: trajectories, metrics, the GP baseline and a smoke run."""

from __future__ import annotations

import inspect
import math
import os
from pathlib import Path
import subprocess
import sys
import warnings

from koopman_nav.bench import prediction as bench
from koopman_nav.bench.trajectories import Circle, Gerono, Line, sample, SmoothRandomPath
from koopman_nav.prediction.gaussian_process import GP_DEFAULTS, gp_forecast
import numpy as np
import pytest


TS_S = 0.2


# (a) trajectories -----------------------------------------------------------------------------


@pytest.mark.parametrize('radius_m, speed_m_s', [(2.0, 0.5), (3.0, 1.0), (5.0, 2.0)])
def test_circle_stays_on_its_circle_at_its_speed(radius_m, speed_m_s):
    circle = Circle(radius_m=radius_m, speed_m_s=speed_m_s, center_m=(1.0, -0.5, 1.5),
                    phase_rad=0.3)
    dt_s = 1e-3
    t = np.arange(0.0, 60.0, dt_s)
    positions = circle.position(t)
    assert positions.shape == (t.size, 3)
    np.testing.assert_allclose(np.hypot(positions[:, 0] - 1.0, positions[:, 1] + 0.5),
                               radius_m, rtol=1e-12)
    np.testing.assert_allclose(positions[:, 2], 1.5)
    chord_speed = np.linalg.norm(np.diff(positions, axis=0), axis=1) / dt_s
    np.testing.assert_allclose(chord_speed, speed_m_s, rtol=1e-6)


@pytest.mark.parametrize('half_size_m, mean_speed_m_s', [(2.0, 0.5), (3.0, 1.0), (5.0, 2.0)])
def test_gerono_mean_speed_matches_the_requested_speed(half_size_m, mean_speed_m_s):
    gerono = Gerono(half_size_m=half_size_m, mean_speed_m_s=mean_speed_m_s)
    period_s = 2.0 * math.pi / gerono.parameter_rate_rad_s
    dt_s = period_s / 20_000
    positions = gerono.position(np.arange(0.0, 3.0 * period_s, dt_s))
    mean_speed = np.linalg.norm(np.diff(positions, axis=0), axis=1).sum() / (
        (positions.shape[0] - 1) * dt_s)
    assert mean_speed == pytest.approx(mean_speed_m_s, rel=0.02)
    x = positions[:, 0] - gerono.center_m[0]
    y = positions[:, 1] - gerono.center_m[1]
    assert np.max(np.abs(x)) == pytest.approx(half_size_m, rel=1e-6)
    assert np.max(np.abs(y)) == pytest.approx(half_size_m / 2.0, rel=1e-6)


def test_random_path_is_reproducible_from_its_seed():
    t = np.arange(0.0, 100.0, TS_S)
    first = SmoothRandomPath(seed=7, duration_s=100.0).position(t)
    again = SmoothRandomPath(seed=7, duration_s=100.0).position(t)
    other = SmoothRandomPath(seed=8, duration_s=100.0).position(t)
    np.testing.assert_array_equal(first, again)
    assert np.max(np.linalg.norm(first - other, axis=1)) > 1.0
    speed = np.linalg.norm(np.diff(first, axis=0), axis=1) / TS_S
    assert 0.2 < speed.min() and speed.max() < 3.0
    with pytest.raises(ValueError):
        SmoothRandomPath(seed=7, duration_s=100.0).position(np.array([101.0]))


def test_sample_adds_seeded_noise_to_the_truth():
    t, truth, measured = sample(Line(speed_m_s=1.0), 150.0, TS_S, 0.05,
                                np.random.default_rng(3))
    assert t.shape == (751,) and truth.shape == measured.shape == (751, 3)
    np.testing.assert_allclose(t[1] - t[0], TS_S)
    assert np.std(measured - truth) == pytest.approx(0.05, rel=0.1)
    _, _, repeated = sample(Line(speed_m_s=1.0), 150.0, TS_S, 0.05, np.random.default_rng(3))
    np.testing.assert_array_equal(measured, repeated)


# (b) evaluation and aggregation ---------------------------------------------------------------


def test_summary_of_a_hand_made_error_array():
    run_a = np.array([[0.1, 0.2, 0.3],
                      [1.0, 2.0, 6.0]])
    run_b = np.array([[0.0, 0.0, 0.4],
                      [np.nan, np.nan, np.nan]])  # a failed instant
    results = [bench.InstantErrors(np.array([10, 15]), run_a),
               bench.InstantErrors(np.array([10, 15]), run_b, failures=1, first_failure='x')]
    scored = [[0.1, 0.2, 0.3], [1.0, 2.0, 6.0], [0.0, 0.0, 0.4]]
    rmse = [math.sqrt(sum(e * e for e in row) / len(row)) for row in scored]
    mae = [sum(row) / len(row) for row in scored]
    worst = [max(row) for row in scored]

    summary = bench.summarize(results, blowup_m=5.0)

    assert summary.rmse_m == pytest.approx(sum(rmse) / 3)
    assert summary.mae_m == pytest.approx(sum(mae) / 3)
    assert summary.max_m == pytest.approx(sum(worst) / 3)
    assert (summary.blowups, summary.instants, summary.failures) == (1, 3, 1)


def test_evaluate_scores_against_the_truth_and_counts_failures():
    cfg = bench.QUICK
    _, truth, _ = sample(Line(speed_m_s=2.0), 40.0, TS_S, 0.0, np.random.default_rng(0))
    instants = bench.prediction_instants(cfg, 20, truth.shape[0])
    assert instants[0] == 19 and np.all(instants + cfg.horizon_steps < truth.shape[0])
    exact = bench.evaluate(truth, truth, instants, bench.MethodSpec('cv', 'constant_velocity'),
                           steps=cfg.horizon_steps, ts_s=TS_S, history_len=20)
    assert exact.errors_m.shape == (instants.size, cfg.horizon_steps)
    assert exact.failures == 0 and np.nanmax(exact.errors_m) < 1e-9
    broken = bench.evaluate(truth, truth, instants, bench.MethodSpec('bad', 'no-such-method'),
                            steps=cfg.horizon_steps, ts_s=TS_S, history_len=20)
    assert broken.failures == instants.size and np.all(np.isnan(broken.errors_m))
    assert 'ValueError' in broken.first_failure


# (c) the GP baseline -------------------------------------------------------------------------


def test_gp_defaults_match_the_signature():
    parameters = inspect.signature(gp_forecast).parameters
    assert {name: parameters[name].default for name in GP_DEFAULTS} == GP_DEFAULTS


def test_gp_predicts_a_noisy_constant_velocity_line(rng):
    velocity = np.array([0.8, -0.6, 0.1])
    t = TS_S * np.arange(76)
    truth = np.array([2.0, 1.0, 1.5]) + t[:, None] * velocity
    history = truth + rng.normal(0.0, 0.01, truth.shape)
    predicted = gp_forecast(history, 5, TS_S, window_s=10.0)
    expected = truth[-1] + TS_S * np.arange(1, 6)[:, None] * velocity
    assert predicted.shape == (5, 3)
    assert np.linalg.norm(predicted[-1] - expected[-1]) < 0.1
    np.testing.assert_array_equal(predicted, gp_forecast(history, 5, TS_S, window_s=10.0))


def test_gp_handles_a_constant_axis(rng):
    t = TS_S * np.arange(40)
    history = np.column_stack([np.sin(0.5 * t), 0.3 * t, np.full_like(t, 1.5)])
    history[:, :2] += rng.normal(0.0, 0.01, (t.size, 2))
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        predicted = gp_forecast(history, 10, TS_S)
    assert np.all(np.isfinite(predicted))
    np.testing.assert_array_equal(predicted[:, 2], 1.5)


def test_gp_rejects_bad_arguments():
    history = np.zeros((10, 3))
    for kwargs in ({'steps': 0, 'ts': TS_S}, {'steps': 3, 'ts': 0.0},
                   {'steps': 3, 'ts': TS_S, 'window_s': -1.0}):
        with pytest.raises(ValueError):
            gp_forecast(history, **kwargs)


# (d) smoke run of the benchmark --------------------------------------------------------------


@pytest.mark.integration
def test_quick_benchmark_writes_its_report(tmp_path: Path, monkeypatch, capsys):
    """
    Check that ``--quick`` writes the report (Tables I and II, targets, protocol) and figures.

    In the test process, on a smaller quick grid (one run per family, a shorter trajectory,
    fewer timing repetitions), so the whole command runs in seconds.
    """
    from dataclasses import replace as dc_replace

    from koopman_nav.bench.prediction import cli

    small = dc_replace(cli.QUICK, runs_per_family=1, duration_s=40.0, workers=1,
                       timing_rounds=1, timing_reps=10, timing_gp_reps=1, timing_warmup=1)
    monkeypatch.setattr(cli, 'QUICK', small)
    assert cli.main(['--quick', '--out', str(tmp_path)]) == 0
    report = (tmp_path / 'report.md').read_text(encoding='utf-8')
    for heading in ('Table I', 'Table II', 'Targets', 'Protocol'):
        assert heading in report
    assert 'Table I' in capsys.readouterr().out
    for name in ('fig4_lifting.png', 'fig5_step_and_history.png'):
        assert (tmp_path / name).stat().st_size > 0


@pytest.mark.process
def test_the_benchmark_runs_as_a_module(tmp_path: Path, repo_root: Path):
    """Check that ``python -m koopman_nav.bench.prediction`` is the command line (its help)."""
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(
        [str(repo_root)] + ([env['PYTHONPATH']] if env.get('PYTHONPATH') else []))
    completed = subprocess.run([sys.executable, '-m', 'koopman_nav.bench.prediction', '--help'],
                               env=env, cwd=tmp_path, capture_output=True, text=True,
                               timeout=120)
    assert completed.returncode == 0, completed.stderr[-3000:]
    assert '--quick' in completed.stdout and 'prediction benchmark' in completed.stdout


@pytest.mark.integration
def test_ablation_has_a_row_per_setting_and_the_paper_is_worst():
    from dataclasses import replace as dc_replace

    from koopman_nav.bench import ablation
    from koopman_nav.bench.prediction.protocol import QUICK
    cfg = dc_replace(QUICK, runs_per_family=1, duration_s=45.0, workers=1,
                     noise_levels_m=(QUICK.target_noise_m,))
    report = ablation.run_ablation(cfg)
    rows = [line for line in report.splitlines()
            if line.startswith('| ') and 'setting' not in line]
    assert [row.split(' | ')[0][2:] for row in rows] == [s.label for s in ablation.SETTINGS]
    circle = {row.split(' | ')[0][2:]: float(row.split(' | ')[2]) for row in rows}
    assert circle['default'] < circle['A'] < circle['paper']


# (e) the real-data benchmark, on a tiny directory of the same layout ------------------------


def _write_real_layout(root: Path) -> None:
    t = np.arange(120) * 0.2
    (root / 'euroc').mkdir(parents=True)
    (root / 'uzh_fpv').mkdir()
    (root / 'eth_ucy').mkdir()
    drone = np.column_stack([t, 3 * np.cos(t / 3), 3 * np.sin(t / 3), 1 + 0 * t])
    for folder in ('euroc', 'uzh_fpv'):
        np.savetxt(root / folder / 'run.csv', drone, delimiter=',', header='t,x,y,z',
                   comments='', fmt='%.4f')
    rows = [[track, time_s, 0.5 * time_s + track, 0.1 * track, 0.0]
            for track in (1, 2) for time_s in t[:40]]
    np.savetxt(root / 'eth_ucy' / 'scene_ts0.2.csv', rows, delimiter=',',
               header='track,t,x,y,z', comments='', fmt='%.4f')


@pytest.mark.integration
def test_real_benchmark_scores_every_group_and_writes_its_report(tmp_path: Path):
    from koopman_nav.bench.prediction import real, real_report
    _write_real_layout(tmp_path / 'data')
    sequences = real.load_sequences(tmp_path / 'data', 0.2)
    assert {s.group for s in sequences} == set(real.GROUPS)
    assert len([s for s in sequences if s.group == real.PEOPLE][0].tracks) == 2
    cfg = real.RealConfig(gp_origin_stride=10)
    results = real.evaluate_sequences(sequences, cfg)
    people = [r for r in results if r.group == real.PEOPLE][0].result
    # a person walking in a straight line: constant velocity is exact, the mixture follows it
    assert np.mean(people.rmse[real.CV]) < 0.15  # the history noise (0.02 m) only
    assert np.mean(people.rmse[real.STREAMING]) < 2.0 * np.mean(people.rmse[real.CV])
    assert people.streaming_periods > 0 and people.call_ns[real.GP_FAIR]
    report = real_report.render_real(results, cfg, 0.0)
    for heading in ('Per group', 'Targets', 'Per sequence', 'Timing'):
        assert heading in report
    assert 'UZH-FPV: KoopmanPredictor >= 40% below CV' in report
