"""
The closed-loop predictor ablation.

Its quick path gives a sane table for every predictor, and the scenarios written for it load
and validate.
"""

from __future__ import annotations

import json

from koopman_nav.bench import closed_loop as bench
from koopman_nav.sim import load_scenario
import pytest

# Closed-loop missions and benchmarks run through the headless evaluator.
pytestmark = pytest.mark.integration

SHORT_SCENARIO = bench.SCENARIO_DIR / 'single_circle.yaml'
NEW_SCENARIOS = ('triple_orbit.yaml', 'long_crossings.yaml', 'far_figure8.yaml')


@pytest.fixture(scope='module')
def results():
    specs = bench.make_specs([SHORT_SCENARIO], bench.PREDICTORS, seeds=1)
    return bench.run_all(specs)


def test_one_run_per_predictor_with_sane_metrics(results):
    assert [r.spec.predictor for r in results] == list(bench.PREDICTORS)
    for result in results:
        assert result.scenario_name == 'single_circle'
        assert result.metrics['steps'] > 0
        assert result.metrics['min_clearance_m'] is not None
        assert result.min_altitude_m >= 0.0
        assert result.margin_m > 0.0
        assert result.success == (result.metrics['reached_goal']
                                  and result.metrics['collisions'] == 0)
    shares = {r.spec.predictor: r.koopman_share for r in results}
    assert shares['constant_velocity'] is None and shares['static'] is None
    assert 0.0 <= shares['koopman'] <= 1.0


def test_summaries_and_table_cover_every_predictor(results):
    summaries = bench.summarize(results)
    assert [(s.scenario, s.predictor) for s in summaries] == [
        ('single_circle', predictor) for predictor in bench.PREDICTORS]
    for summary in summaries + bench.totals(results):
        assert summary.runs == 1
        assert 0.0 <= summary.success_rate <= 1.0
        assert 0 <= summary.collision_runs <= summary.runs
        assert 0 <= summary.under_margin_runs <= summary.runs
        assert summary.clearance_min_m <= summary.clearance_mean_m
        assert summary.rmse_mean_m is None or summary.rmse_mean_m >= 0.0
        assert summary.fallbacks >= 0
    report = bench.render_report(results, seeds=1, wall_s=1.0, jobs=1)
    rows = [line for line in report.splitlines() if line.startswith('| single_circle |')]
    assert [row.split(' | ')[1] for row in rows] == list(bench.PREDICTORS)
    totals = [line for line in report.splitlines() if line.startswith('| all |')]
    assert len(totals) == len(bench.PREDICTORS)
    columns = bench.HEADER.count(' | ') + 1
    assert all(row.count(' | ') + 1 == columns for row in rows + totals)


def test_main_writes_the_runs_as_json(tmp_path, capsys):
    out = tmp_path / 'runs.json'
    assert bench.main(['--seeds', '1', '--scenarios', str(SHORT_SCENARIO), '--predictors',
                       'static', '--no-time-budget', '--json', str(out)]) == 0
    assert '| single_circle | static | 1 |' in capsys.readouterr().out
    document = json.loads(out.read_text(encoding='utf-8'))
    assert [run['predictor'] for run in document['runs']] == ['static']
    assert 0.0 <= document['summaries'][0]['success_rate'] <= 1.0
    assert document['solver_time_limit_s'] == bench.UNBOUNDED_TIME_LIMIT_S


def test_main_rejects_an_invalid_scenario(tmp_path, capsys):
    broken = tmp_path / 'broken.yaml'
    broken.write_text('name: broken\n', encoding='utf-8')
    assert bench.main(['--scenarios', str(broken)]) == bench.EXIT_INVALID
    assert 'missing required key' in capsys.readouterr().err


def test_no_time_budget_lifts_only_the_solver_time_limit():
    nodes, lifted = bench.bench_configs(), bench.bench_configs(time_budget=False)
    assert lifted.mpc.time_limit_s == bench.UNBOUNDED_TIME_LIMIT_S > nodes.mpc.time_limit_s
    assert lifted.mpc.max_iter == nodes.mpc.max_iter
    assert lifted.prediction == nodes.prediction and lifted.tracking == nodes.tracking


@pytest.mark.parametrize('name', NEW_SCENARIOS)
def test_new_scenarios_load_and_validate(name):
    scenario = load_scenario(bench.SCENARIO_DIR / name)
    assert scenario.name == name.removesuffix('.yaml')
    assert scenario.obstacles
    assert scenario.wind.gust_std > 0.0  # the seeds differ by more than the LiDAR noise
