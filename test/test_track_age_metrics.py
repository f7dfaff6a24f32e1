"""The closed-loop prediction error by track age: the evaluator's figure and the summary's."""

from __future__ import annotations

import math

from koopman_nav.bench.monte_carlo_summary import pool_age_figures, render_age_table, Row
from koopman_nav.evaluate import RunLog
from koopman_nav.evaluator.metrics import age_bin, prediction_by_age, YOUNG_SAMPLES
from koopman_nav.pipeline import TrackPrediction
import numpy as np

TS = 0.2  # [s]
HORIZON = 15  # steps: 3 s ahead at Ts


def _log(periods, offsets, samples):
    """
    Log ``periods`` periods of one still obstacle at the origin, predicted with constant errors.

    Each period every track i predicts the obstacle ``offsets[i]`` [m] off along x at every
    step, from ``samples[i]`` samples of history.
    """
    truth = [np.zeros((1, 3)) for _ in range(periods + HORIZON + 1)]
    predictions = [[TrackPrediction(i + 1, np.tile([offset, 0.0, 0.0], (HORIZON + 1, 1)), 0.5)
                    for i, offset in enumerate(offsets)] for _ in range(periods)]
    return RunLog(truth_centres=truth, predictions=predictions,
                  prediction_samples=[list(samples) for _ in range(periods)])


def test_the_error_is_binned_by_the_samples_each_prediction_was_made_from():
    log = _log(4, offsets=[1.0, 0.5, 0.2], samples=[3, 30, 200])
    figures = prediction_by_age(log, HORIZON, TS)
    assert figures['predictions'] == 12 and math.isclose(figures['young_share'], 1 / 3)
    bins = figures['bins']
    assert bins['<12']['predictions'] == 4 and bins['25-50']['predictions'] == 4
    assert bins['>=50']['predictions'] == 4 and bins['12-25']['predictions'] == 0
    assert math.isclose(bins['<12']['rmse_m'], 1.0)
    assert math.isclose(bins['<12']['rmse_1s_m'], 1.0)
    assert math.isclose(bins['25-50']['rmse_3s_m'], 0.5)
    assert bins['<12']['scored_1s'] == 4 and bins['<12']['scored_3s'] == 4
    assert bins['12-25']['rmse_m'] is None
    assert age_bin(YOUNG_SAMPLES - 1) == '<12' and age_bin(YOUNG_SAMPLES) == '12-25'
    assert age_bin(None) is None


def test_predictions_without_a_track_or_far_from_any_obstacle_are_not_counted():
    log = _log(2, offsets=[0.3, 5.0], samples=[None, 3])  # no track; clutter 5 m away
    figures = prediction_by_age(log, HORIZON, TS)
    assert figures['predictions'] == 0 and figures['young_share'] is None


def test_pooled_figures_equal_those_of_all_the_predictions_at_once():
    first = prediction_by_age(_log(3, [1.0, 0.4], [5, 60]), HORIZON, TS)
    second = prediction_by_age(_log(5, [0.2, 1.2], [8, 60]), HORIZON, TS)
    pooled = pool_age_figures([first, second, None])
    assert pooled['runs'] == 2 and pooled['predictions'] == 16
    assert math.isclose(pooled['young_share'], 0.5)
    young = pooled['bins']['<12']
    assert young['predictions'] == 8
    assert math.isclose(young['rmse_m'], math.sqrt((3 * 1.0 + 5 * 0.04) / 8))
    assert math.isclose(pooled['bins']['>=50']['rmse_3s_m'], math.sqrt((3 * 0.16 + 5 * 1.44) / 8))


def test_the_summary_has_an_age_table_only_with_figures():
    row = Row('koopman', ages=[prediction_by_age(_log(4, [1.0, 0.5], [3, 30]), HORIZON, TS)])
    table = render_age_table([row, Row('oracle_truth')])
    assert '| koopman | 8 | 50.0 % |' in table and 'oracle_truth' not in table
    assert '1.00 / 1.00 / 1.00 (4)' in table
    assert render_age_table([Row('koopman')]) == ''
