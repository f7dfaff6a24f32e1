"""The per-period shortcuts of the streaming predictor give what the general code gives."""

from __future__ import annotations

from koopman_nav.prediction import KoopmanConfig, KoopmanPredictor
from koopman_nav.prediction._validation import check_steps
from koopman_nav.prediction.edmd import fit_koopman, FitError
from koopman_nav.prediction.mixture import noise_variance, OnlineMixture
from koopman_nav.prediction.selection import (fit_ranked, roll, roll_buffer, smoothed_tail,
                                              smoothed_window)
from koopman_nav.prediction.smoothing import savgol_matrix
from koopman_nav.prediction.snapshots import shared_snapshots, snapshots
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


def test_ranks_of_one_window_share_its_snapshots_and_fit_as_alone():
    # The warm-up's ranks 3 and 5 fit the same window: inside shared_snapshots the second fit
    # reuses the first one's lifted pairs, and both models equal those fitted alone.
    warmup = KoopmanConfig().for_history(30)
    rank_3, rank_5 = warmup.candidates()
    assert (rank_3.rank, rank_5.rank) == (3, 5)
    smoothed = smoothed_window(_track(30), rank_3)
    alone = [fit_koopman(smoothed, config) for config in (rank_3, rank_5)]
    assert snapshots(smoothed, rank_3) is not snapshots(smoothed, rank_5)
    with shared_snapshots():
        assert snapshots(smoothed, rank_3) is snapshots(smoothed, rank_5)
        assert snapshots(smoothed.copy(), rank_3) is not snapshots(smoothed, rank_3)
        shared = [fit_koopman(smoothed, config) for config in (rank_3, rank_5)]
    for one, other in zip(alone, shared):
        assert np.array_equal(one.factors[0], other.factors[0])
        assert np.array_equal(one.factors[1], other.factors[1])
        assert all(np.array_equal(a, b) for a, b in zip(one.reduced, other.reduced))
    history = _track(30)
    assert np.array_equal(fit_ranked(history, (rank_5, rank_3), 15).predictions,
                          fit_ranked(history, (rank_5,), 15).predictions)


def test_deferred_noise_estimate_is_of_the_samples_it_would_have_been_made_of():
    # Before any step has residuals the radius does not read the noise, so its estimate waits;
    # when it is made it must still be of the samples at the first radius after the refit.
    config = KoopmanConfig(warmup_refit_every_sample=False)
    predictor = KoopmanPredictor(config)
    positions = _track(60, seed=4)
    predictor._preload(positions[:30])
    predictor.refit()
    first = None
    for index in range(30, 60):
        predictor._append(index * TS, positions[index])
        if first is None:
            first = predictor._samples.rows[-config.conformal_window:, 1:].copy()
        radius = predictor.forecast(15).radius
        if predictor._mixture.uses_noise:
            break
    assert predictor._mixture.uses_noise and index > 30  # the estimate was deferred
    noise = noise_variance(first, config.noise_savgol_window, config.savgol_polyorder)
    assert noise > 0.0
    assert np.array_equal(radius, predictor._mixture.radius(15, noise))


def test_mixture_levels_equal_with_and_without_the_finiteness_shortcut():
    fast, general = _fed_mixture(40), _fed_mixture(0)
    rng = np.random.default_rng(3)
    for k in range(40):  # the same stream as _fed_mixture, the shortcut kept off
        general._finite_slots = 0
        general.observe(k * TS, rng.normal(size=3))
        forecasts = rng.normal(size=(3, 5, 3))
        general.record(k * TS, forecasts, forecasts.mean(axis=0))
    assert fast._finite_slots == fast.steps
    assert np.array_equal(fast.levels, general.levels)
    assert np.array_equal(fast.radius(5, 1e-4), general.radius(5, 1e-4))


def test_mixture_keeps_the_newest_residuals_of_each_step():
    mixture, rng = _fed_mixture(0), np.random.default_rng(3)
    combined, observed = {}, {}
    for k in range(40):
        observed[k] = rng.normal(size=3)
        mixture.observe(k * TS, observed[k])
        forecasts = rng.normal(size=(3, 5, 3))
        combined[k] = forecasts.mean(axis=0)
        mixture.record(k * TS, forecasts, combined[k])
    for step in range(1, 6):
        residuals = [np.linalg.norm(combined[k - step][step - 1] - observed[k])
                     for k in range(step, 40)][-mixture.window:]
        assert np.allclose(np.sort(mixture._residuals[step - 1]), np.sort(residuals),
                           rtol=0.0, atol=1e-12)
