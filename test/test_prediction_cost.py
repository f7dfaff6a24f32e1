"""The per-period shortcuts of the streaming predictor give what the general code gives."""

from __future__ import annotations

from koopman_nav.prediction import KoopmanConfig, KoopmanPredictor
from koopman_nav.prediction._validation import check_steps
from koopman_nav.prediction.edmd import FitError
from koopman_nav.prediction.mixture import OnlineMixture
from koopman_nav.prediction.selection import fit_ranked, roll, roll_buffer, smoothed_tail
from koopman_nav.prediction.smoothing import savgol_matrix
import numpy as np
import pytest

TS = 0.2


def _track(samples: int, seed: int = 0) -> np.ndarray:
    t = np.arange(samples) * TS
    rng = np.random.default_rng(seed)
    return (np.column_stack([3.0 * np.cos(0.4 * t), 3.0 * np.sin(0.4 * t), 1.0 + 0.1 * t])
            + rng.normal(0.0, 0.02, (samples, 3)))


def _stream(predictor: KoopmanPredictor, positions: np.ndarray) -> None:
    for index, position in enumerate(positions):
        predictor.update(index * TS, position)
        if index % predictor.config.kappa_samples == 0:
            predictor.refit()
        predictor.forecast(15)


def test_a_second_track_rebuilds_no_smoothing_operator():
    # Each track walks through every buffer length; the cache must hold them all (it held
    # 64 and every new track rebuilt them, about 0.5 ms each).
    _stream(KoopmanPredictor(KoopmanConfig()), _track(200, seed=1))
    misses = savgol_matrix.cache_info().misses
    _stream(KoopmanPredictor(KoopmanConfig()), _track(200, seed=2))
    assert savgol_matrix.cache_info().misses == misses


@pytest.mark.parametrize('options', [{}, {'rollout': 'shift', 'rank': 0},
                                     {'rollout': 'shift', 'rank': 0, 'delay_lags': (0, 3, 6)},
                                     {'delay_lags': (0, 3, 6), 'rank': 3}])
def test_roll_buffer_equals_roll_from_the_smoothed_tail(options):
    config = KoopmanConfig(**options)
    history = _track(160)
    model = fit_ranked(history, (config,)).model
    assert model is not None
    expected = roll(model, smoothed_tail(history, config), 15, config)
    assert np.array_equal(roll_buffer(model, history, 15, config), expected)


def test_roll_buffer_raises_where_roll_raises():
    config = KoopmanConfig()
    history = _track(160)
    model = fit_ranked(history, (config,)).model
    slow = KoopmanConfig(max_speed_m_s=0.5)  # the circle moves at 1.2 m/s
    with pytest.raises(FitError, match='exceeds max_speed_m_s') as expected:
        roll(model, smoothed_tail(history, slow), 15, slow)
    with pytest.raises(FitError, match='exceeds max_speed_m_s') as raised:
        roll_buffer(model, history, 15, slow)
    assert str(raised.value) == str(expected.value)


def _fed_mixture(samples: int) -> OnlineMixture:
    rng = np.random.default_rng(3)
    mixture = OnlineMixture(3, 5, TS, forgetting=0.97, sharpness=5.0, floor_m=1e-3,
                            coverage=0.9, window=8, min_residuals=4, prior_speed_m_s=2.0,
                            adaptation=0.01, noise_factor=4.5)
    for k in range(samples):
        mixture.observe(k * TS, rng.normal(size=3))
        forecasts = rng.normal(size=(3, 5, 3))
        mixture.record(k * TS, forecasts, forecasts.mean(axis=0))
    return mixture


@pytest.mark.parametrize('samples', [1, 3, 6, 12, 40])
def test_mixture_shortcuts_equal_the_general_computation(samples):
    mixture = _fed_mixture(samples)
    weights, radius = mixture.weights().copy(), mixture.radius(5, 1e-4)
    # the general path: no steady-state flag set, caches dropped
    mixture._all_scored = mixture._all_known = False
    mixture._cached_weights = mixture._cached_radius = None
    assert np.array_equal(mixture.weights(), weights)
    assert np.array_equal(mixture.radius(5, 1e-4), radius)


def test_mixture_flags_follow_the_evidence():
    young, steady = _fed_mixture(3), _fed_mixture(40)
    assert not young._all_scored and not young._all_known
    assert steady._all_scored and steady._all_known and steady._all_full
    assert np.array_equal(steady.evidence, steady._score[-1])
    steady.reset()
    assert not (steady._all_scored or steady._all_known or steady._all_full)
    assert not steady.evidence.any() and not steady.loss.any()


def test_check_steps_shortcut_keeps_the_checks():
    assert check_steps(15) == 15
    assert check_steps(np.int64(4)) == 4
    for bad in (0, -1, True, 2.0):
        with pytest.raises(ValueError, match='steps'):
            check_steps(bad)
