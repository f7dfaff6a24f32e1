"""Tests of the obstacle-position predictors (koopman_nav.prediction), no ROS involved."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from koopman_nav.prediction import (forecast, koopman_forecast, KoopmanConfig, KoopmanPredictor,
                                    make_lift, select_config)
from koopman_nav.prediction.edmd import fractional_power
from koopman_nav.prediction.smoothing import savgol_matrix
import numpy as np
import pytest
from scipy.linalg import fractional_matrix_power
from scipy.signal import savgol_filter

TS = 0.2
# The Koopman expert alone, without the online mixture's baseline experts.
ALONE = {'mixture_cv_windows': (), 'mixture_position_windows': (), 'mixture_damping_s': ()}
# The online selection the default preset had before the mixture replaced it.
SELECTING = {'select_lag_spacings': (5, 10), 'select_savgol_windows': (11, 21, 41),
             'select_ranks': (5,), 'select_constant_velocity': True}


def circle(t: np.ndarray, radius: float = 3.0, speed: float = 1.0) -> np.ndarray:
    rate = speed / radius
    return np.column_stack([1.0 + radius * np.cos(rate * t), -0.5 + radius * np.sin(rate * t),
                            1.5 + 0.0 * t])


def line(t: np.ndarray) -> np.ndarray:
    return np.array([4.0, -2.0, 1.0]) + np.outer(t, [0.8, 0.59, 0.1])


def exact_case(trajectory, samples: int, steps: int):
    t = np.arange(samples + steps) * TS
    positions = trajectory(t)
    return positions[:samples], positions[samples:]


# --- exactly representable trajectories are predicted exactly -------------------------------

@pytest.mark.parametrize('preset', ['default', 'paper'])
@pytest.mark.parametrize('lifting', ['p', 'pv', 'pva'])
@pytest.mark.parametrize('trajectory', [circle, line], ids=['circle', 'constant_velocity'])
def test_exact_trajectory_is_predicted_to_1e6(preset, lifting, trajectory):
    history, future = exact_case(trajectory, 200, 15)
    predicted = forecast(history, 15, ts=TS, preset=preset, lifting=lifting, savgol_window=0)
    assert np.abs(predicted - future).max() < 1e-6


@pytest.mark.parametrize('rollout', ['shift', 'lifted'])
@pytest.mark.parametrize('steps', [1, 2, 5, 16, 17, 40])
def test_rollout_modes_agree_with_truth_for_any_horizon(rollout, steps):
    history, future = exact_case(circle, 200, steps)
    predicted = forecast(history, steps, ts=TS, rollout=rollout, savgol_window=0)
    assert predicted.shape == (steps, 3)
    assert np.abs(predicted - future).max() < 1e-6


def test_noisy_circle_beats_constant_velocity(rng):
    t = np.arange(300) * TS
    truth = circle(t)
    measured = truth + rng.normal(0.0, 0.05, truth.shape)
    errors = {}
    for method in ('koopman', 'constant_velocity'):
        sq = []
        for k in range(150, 285, 5):
            predicted = forecast(measured[:k + 1], 15, ts=TS, method=method)
            sq.append(np.mean(np.sum((predicted - truth[k + 1:k + 16]) ** 2, axis=1)))
        errors[method] = np.sqrt(np.mean(sq))
    assert errors['koopman'] < 0.1
    assert errors['koopman'] < 0.2 * errors['constant_velocity']


def test_prediction_is_translation_invariant():
    history, _ = exact_case(circle, 200, 15)
    noisy = history + np.random.default_rng(3).normal(0.0, 0.05, history.shape)
    shift = np.array([1000.0, -250.0, 7.0])
    base = forecast(noisy, 15, ts=TS)
    moved = forecast(noisy + shift, 15, ts=TS)
    assert np.allclose(moved - shift, base, atol=1e-6)


# --- lifting functions ---------------------------------------------------------------------

@pytest.mark.parametrize('name', ['p', 'pv', 'pva'])
@pytest.mark.parametrize('constant', [False, True])
@pytest.mark.parametrize('lags', [(0, 3, 6), (0, 5, 10, 15, 20, 25, 30)])
def test_lift_inverse_recovers_state(rng, name, constant, lags):
    lift = make_lift(name, lags, TS, constant)
    theta = rng.normal(size=(7, 3 * len(lags)))
    psi = lift.transform(theta)
    assert psi.shape == (7, lift.dim)
    assert np.array_equal(lift.inverse(psi), theta)


def test_pva_lift_holds_velocity_and_acceleration():
    lags = (0, 3, 6)
    t = np.array([0.0, -0.6, -1.2])  # the lag times of theta at k
    accel, velocity = np.array([0.5, -1.0, 0.2]), np.array([1.0, 2.0, -0.5])
    positions = velocity * t[:, None] + 0.5 * accel * t[:, None] ** 2
    psi = make_lift('pva', lags, TS, False).transform(positions.reshape(-1))
    assert psi.shape == (9 + 6 + 3,)
    # v_0 is the mean velocity over [k-3, k], i.e. the velocity at t = -0.3 s
    assert np.allclose(psi[9:12], velocity + accel * -0.3)
    assert np.allclose(psi[15:18], accel)


def test_unknown_lift_and_bad_lags_are_rejected():
    with pytest.raises(ValueError, match='lifting'):
        make_lift('pvaj', (0, 3, 6), TS, False)
    with pytest.raises(ValueError, match='delay_lags'):
        make_lift('p', (0, 6, 3), TS, False)
    with pytest.raises(ValueError, match='needs at least 3'):
        make_lift('pva', (0, 3), TS, False)


# --- numerical building blocks ---------------------------------------------------------------

def test_savgol_matrix_equals_scipy_filter(rng):
    data = rng.normal(size=(52, 3))
    assert np.allclose(savgol_matrix(52, 11, 3) @ data,
                       savgol_filter(data, 11, 3, axis=0, mode='interp'), atol=1e-12)


def test_eig_fractional_power_matches_scipy(rng):
    matrix = np.eye(6) + 0.05 * rng.normal(size=(6, 6))
    assert np.allclose(fractional_power(matrix, 0.2),
                       np.real(fractional_matrix_power(matrix, 0.2)), atol=1e-10)
    assert np.allclose(np.linalg.matrix_power(fractional_power(matrix, 0.2), 5), matrix,
                       atol=1e-8)


def test_paper_preset_uses_kappa_snapshots_and_fractional_power():
    config = KoopmanConfig(preset='paper')
    assert (config.history_vectors, config.snapshots, config.delay_lags) == (
        10, 'kappa', (0, 3, 6))
    assert config.window_samples == 5 * 9 + 7
    history, _ = exact_case(circle, 60, 1)
    predictor = KoopmanPredictor(config)
    for k, position in enumerate(history):
        predictor.update(k * TS, position)
    assert predictor.refit()
    model = predictor.model
    assert np.allclose(np.linalg.matrix_power(model.operator, 5), model.operator_kappa,
                       atol=1e-6)


# --- fallbacks ----------------------------------------------------------------------------

def test_short_history_falls_back_to_constant_velocity():
    history = line(np.arange(8) * TS)
    result = koopman_forecast(history, 5, KoopmanConfig())
    assert result.method == 'constant_velocity'
    assert 'insufficient history' in result.fallback_reason
    future = line((8 + np.arange(5)) * TS)
    assert np.allclose(result.positions, future)


def test_single_sample_falls_back_to_constant_position():
    result = koopman_forecast([[1.0, 2.0, 3.0]], 4, KoopmanConfig())
    assert result.method == 'constant_position'
    assert np.allclose(result.positions, [[1.0, 2.0, 3.0]] * 4)


def test_static_obstacle_is_predicted_static():
    history = np.tile([2.0, -1.0, 0.5], (200, 1))
    predicted = forecast(history, 15, ts=TS)
    assert np.allclose(predicted, history[-1], atol=1e-9)


def test_too_fast_rollout_falls_back_and_says_why():
    history, _ = exact_case(lambda t: circle(t, radius=2.0, speed=5.0), 200, 1)
    result = koopman_forecast(history, 15, KoopmanConfig(max_speed_m_s=1.0, **ALONE))
    assert result.method == 'constant_velocity'
    assert 'exceeds max_speed_m_s' in result.fallback_reason
    # the fallback's line fit is capped at the top speed too
    speeds = np.linalg.norm(np.diff(result.positions, axis=0), axis=1) / TS
    assert np.allclose(speeds, 1.0)


def test_paper_preset_on_noise_falls_back_instead_of_blowing_up(rng):
    # The paper's 9 snapshot pairs of a 9-dimensional state fit the noise exactly; whatever the
    # fit does, the prediction must stay physical.
    t = np.arange(60) * TS
    measured = circle(t) + rng.normal(0.0, 0.05, (60, 3))
    for end in range(52, 61):
        predicted = forecast(measured[:end], 20, ts=TS, preset='paper', max_speed_m_s=4.0)
        path = np.vstack([measured[end - 1], predicted])
        assert np.all(np.isfinite(predicted))
        # the first step starts from the smoothed, not the raw, last sample: allow the noise
        assert np.linalg.norm(np.diff(path[1:], axis=0), axis=1).max() / TS <= 4.0 + 1e-9


# --- the incremental predictor ---------------------------------------------------------------

def test_predictor_matches_forecast_after_refit(rng):
    t = np.arange(250) * TS
    measured = circle(t) + rng.normal(0.0, 0.02, (250, 3))
    predictor = KoopmanPredictor(KoopmanConfig())
    assert predictor.fallback_reason == 'not fitted yet'
    for time_s, position in zip(t, measured):
        predictor.update(time_s, position)
    assert predictor.refit()
    assert predictor.operator is not None and predictor.fallback_reason is None
    assert np.allclose(predictor.predict(15), forecast(measured, 15, ts=TS), atol=1e-9)


def test_predictor_uses_stale_operator_from_newest_samples():
    t = np.arange(260) * TS
    truth = circle(t)
    predictor = KoopmanPredictor(KoopmanConfig(savgol_window=0))
    for time_s, position in zip(t[:250], truth[:250]):
        predictor.update(time_s, position)
    predictor.refit()
    for time_s, position in zip(t[250:255], truth[250:255]):
        predictor.update(time_s, position)
    assert np.abs(predictor.predict(5) - truth[255:260]).max() < 1e-6


def test_predictor_buffer_keeps_the_newest_window_through_many_updates():
    predictor = KoopmanPredictor(KoopmanConfig())
    capacity = predictor.config.window_samples
    t = np.arange(5 * capacity + 7) * TS
    for time_s, position in zip(t, line(t)):
        predictor.update(time_s, position)
        assert predictor.sample_count == min(capacity, int(round(time_s / TS)) + 1)
    assert np.array_equal(predictor.history(), line(t[-capacity:]))
    predictor.history()[0] = np.nan  # a copy: the buffer is not exposed
    assert np.all(np.isfinite(predictor.history()))


def test_predictor_resamples_missed_samples():
    t = np.arange(200) * TS
    keep = np.ones(200, bool)
    keep[[50, 90, 91, 150]] = False  # missed scans
    predictor = KoopmanPredictor(KoopmanConfig(savgol_window=0))
    for time_s, position in zip(t[keep], line(t[keep])):
        predictor.update(time_s, position)
    assert np.allclose(predictor.history(), line(t[-predictor.history().shape[0]:]))
    assert predictor.refit()
    assert np.allclose(predictor.predict(3), line((200 + np.arange(3)) * TS), atol=1e-6)


def test_predictor_restarts_after_long_gap():
    predictor = KoopmanPredictor(KoopmanConfig(max_gap_s=1.0))
    for k in range(200):
        predictor.update(k * TS, line(np.array([k * TS]))[0])
    assert predictor.refit()
    predictor.update(200 * TS + 5.0, [0.0, 0.0, 0.0])
    assert predictor.model is None and predictor.sample_count == 1
    assert 'gap' in predictor.fallback_reason
    assert np.allclose(predictor.predict(2), 0.0)


def test_predictor_rejects_bad_updates():
    predictor = KoopmanPredictor()
    with pytest.raises(ValueError, match='predict: no sample yet'):
        predictor.predict(3)
    predictor.update(1.0, [0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match='after the last sample'):
        predictor.update(1.0, [0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match='finite'):
        predictor.update(2.0, [0.0, np.nan, 0.0])
    with pytest.raises(ValueError, match=r'shape \(3,\)'):
        predictor.update(2.0, [0.0, 0.0])
    assert predictor.sample_count == 1
    assert not predictor.refit() and 'insufficient history' in predictor.fallback_reason


# --- bad input gets a ValueError that names it -------------------------------------------

@pytest.mark.parametrize('history, match', [
    (np.zeros((10, 2)), r'shape \(N, 3\)'),
    (np.zeros(3), r'shape \(N, 3\)'),
    (np.zeros((0, 3)), 'at least 1 sample'),
    ([[0.0, np.nan, 1.0]] * 10, 'finite'),
    ([[0.0, np.inf, 1.0]] * 10, 'finite'),
    ('abc', 'history'),
])
def test_bad_history_raises(history, match):
    with pytest.raises(ValueError, match=match):
        forecast(history, 5)


@pytest.mark.parametrize('kwargs, match', [
    ({'steps': 0}, 'steps'), ({'steps': -3}, 'steps'), ({'steps': 2.5}, 'steps'),
    ({'steps': True}, 'steps'), ({'ts': 0.0}, 'ts'), ({'ts': -0.2}, 'ts'),
    ({'ts': float('nan')}, 'ts'), ({'method': 'kalman'}, 'method'),
    ({'preset': 'magic'}, 'preset'), ({'lifting': 'q'}, 'lifting'),
    ({'history_vectors': 1}, 'history_vectors'), ({'rank': -1}, 'rank'),
    ({'snapshots': 'some'}, 'snapshots'), ({'rollout': 'x'}, 'rollout'),
    ({'koopman_period_s': 0.0}, 'koopman_period_s'), ({'windowz': 3}, 'unknown Koopman'),
    ({'method': 'constant_velocity', 'rank': 3}, 'unknown constant_velocity'),
])
def test_bad_arguments_raise(kwargs, match):
    kwargs.setdefault('steps', 5)
    steps = kwargs.pop('steps')
    with pytest.raises(ValueError, match=match):
        forecast(np.zeros((50, 3)), steps, **kwargs)


# --- properties: any finite history gives a finite, bounded prediction ---------------------

finite_histories = hnp.arrays(
    np.float64, st.tuples(st.integers(1, 160), st.just(3)),
    elements=st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False))


@settings(max_examples=150, deadline=None)
@given(history=finite_histories, steps=st.integers(1, 30),
       preset=st.sampled_from(['default', 'paper']))
def test_any_finite_history_gives_finite_bounded_prediction(history, steps, preset):
    config = KoopmanConfig(preset=preset)
    result = koopman_forecast(history, steps, config)
    assert result.positions.shape == (steps, 3)
    assert np.all(np.isfinite(result.positions))
    # Every step is at most max_speed * ts from the previous one; the first starts from the
    # smoothed newest sample, which lies within the span of the data.
    span = np.ptp(history, axis=0).max() if history.shape[0] > 1 else 0.0
    reach = config.max_speed_m_s * TS * steps + 2.0 * span + 1e-6
    assert np.abs(result.positions - history[-1]).max() <= reach
    steps_m = np.linalg.norm(np.diff(result.positions, axis=0), axis=1)
    assert np.all(steps_m <= config.max_speed_m_s * TS + 1e-6)


@settings(max_examples=60, deadline=None)
@given(history=finite_histories)
def test_any_finite_history_constant_velocity_is_finite(history):
    predicted = forecast(history, 10, method='constant_velocity', max_speed_m_s=20.0)
    assert np.all(np.isfinite(predicted))
    assert np.all(np.linalg.norm(np.diff(predicted, axis=0), axis=1) <= 20.0 * TS + 1e-6)


# --- online selection and the growth guard -----------------------------------------------

def test_candidates_start_with_the_configured_one_and_share_its_window():
    config = KoopmanConfig(select_lag_spacings=(10,), select_savgol_windows=(21,))
    candidates = config.candidates()
    assert candidates[0].delay_lags == config.delay_lags
    assert candidates[0].savgol_window == config.savgol_window
    assert {(c.delay_lags[1], c.savgol_window) for c in candidates} == {
        (5, 11), (5, 21), (10, 11), (10, 21)}
    assert {c.window_samples for c in candidates} == {config.window_samples}
    assert not any(c.selects for c in candidates)
    assert KoopmanConfig(preset='paper').candidates() == (KoopmanConfig(preset='paper'),)


def test_selection_prefers_smoothing_on_noisy_slow_motion(rng):
    t = np.arange(300) * TS
    truth = circle(t, radius=5.0, speed=0.5)
    measured = truth + rng.normal(0.0, 0.2, truth.shape)
    config = KoopmanConfig(savgol_window=0, select_lag_spacings=(), select_savgol_windows=(21,))
    selection = select_config(measured[:200], config)
    assert selection.config.savgol_window == 21
    assert selection.scores[1] < 0.8 * selection.scores[0]
    # and choosing pays off against the truth
    errors = {False: [], True: []}
    for k in range(180, 280, 10):
        for selects in errors:
            used = config if selects else config.candidates()[0]
            predicted = koopman_forecast(measured[:k + 1], 15, used).positions
            errors[selects].append(np.linalg.norm(predicted - truth[k + 1:k + 16], axis=1).mean())
    assert np.mean(errors[True]) < np.mean(errors[False])


def test_selection_keeps_the_configured_candidate_at_the_noise_floor():
    history, _ = exact_case(circle, 200, 1)  # noise-free: every candidate is exact
    selection = select_config(history, KoopmanConfig(savgol_window=0,
                                                     select_savgol_windows=(0, 21)))
    assert selection.config == KoopmanConfig(savgol_window=0).candidates()[0]


def test_predictor_falls_through_to_next_candidate(monkeypatch):
    import koopman_nav.prediction.selection as koopman_module
    real_fit = koopman_module.fit_koopman
    history, _ = exact_case(circle, 200, 1)
    config = KoopmanConfig(savgol_window=0, select_lag_spacings=(), select_savgol_windows=(21,))

    def fit_failing_unsmoothed(smoothed, candidate):
        if candidate.savgol_window == 0:
            raise koopman_module.FitError('test: this candidate is unusable')
        return real_fit(smoothed, candidate)

    monkeypatch.setattr(koopman_module, 'fit_koopman', fit_failing_unsmoothed)
    predictor = KoopmanPredictor(config)
    for k, position in enumerate(history):
        predictor.update(k * TS, position)
    assert predictor.refit()
    assert predictor.active_config.savgol_window == 21
    result = koopman_forecast(history, 5, config)
    assert result.method == 'koopman' and result.config.savgol_window == 21


def test_predictor_repeats_selection_only_every_selection_period():
    history, _ = exact_case(circle, 260, 1)
    predictor = KoopmanPredictor(KoopmanConfig(selection_period_s=5.0, **SELECTING))
    for k, position in enumerate(history[:200]):
        predictor.update(k * TS, position)
    predictor.refit()
    first = predictor.selection
    assert first is not None and len(first.scores) == len(predictor.config.candidates())
    for k in range(200, 220):  # 4 s later: same selection
        predictor.update(k * TS, history[k])
    predictor.refit()
    assert predictor.selection is first
    for k in range(220, 230):  # 6 s after the first: selected again
        predictor.update(k * TS, history[k])
    predictor.refit()
    assert predictor.selection is not first


def test_growing_fit_is_rejected_by_the_growth_guard():
    # an outward spiral growing 15 % per second: exactly linear, but not a plausible obstacle
    t = np.arange(151) * TS
    scale = 1.15 ** t
    history = np.column_stack([scale * np.cos(0.3 * t), scale * np.sin(0.3 * t), 1.0 + 0.0 * t])
    options = {'savgol_window': 0, 'max_speed_m_s': 1000.0, 'select_lag_spacings': (),
               'select_savgol_windows': ()}
    guarded = koopman_forecast(history, 5, KoopmanConfig(max_growth_per_s=1.1, **options))
    assert guarded.method == 'constant_velocity'
    assert 'unstable fit' in guarded.fallback_reason
    free = koopman_forecast(history, 5, KoopmanConfig(max_growth_per_s=1.2, **options))
    assert free.method == 'koopman'
    future_t = (151 + np.arange(5)) * TS
    future = np.column_stack([1.15 ** future_t * np.cos(0.3 * future_t),
                              1.15 ** future_t * np.sin(0.3 * future_t), 1.0 + 0.0 * future_t])
    assert np.abs(free.positions - future).max() < 1e-6


def test_paper_preset_has_no_selection_and_no_growth_guard():
    config = KoopmanConfig(preset='paper')
    assert not config.selects and config.max_growth_per_s == float('inf')


@pytest.mark.integration
def test_constant_velocity_is_chosen_when_it_validates_better(rng):
    from koopman_nav.bench.trajectories import sample, SmoothRandomPath
    _, truth, measured = sample(SmoothRandomPath(seed=1), 150.0, TS, 0.05, rng)
    config = KoopmanConfig(**SELECTING)
    chosen = []
    for k in range(160, 700, 10):
        history = measured[k + 1 - config.window_samples:k + 1]  # what a predictor buffers
        selection = select_config(history, config)
        result = koopman_forecast(history, 15, config)
        if selection.prefers_constant_velocity:
            assert result.method == 'constant_velocity'
            assert result.fallback_reason.startswith('validation: constant velocity')
            chosen.append(k)
        else:
            assert result.fallback_reason is None or 'validation' not in result.fallback_reason
    assert chosen  # random turns: at some instants no linear model of the buffer does better
    off = select_config(measured[:chosen[0] + 1],
                        KoopmanConfig(**{**SELECTING, 'select_constant_velocity': False}))
    assert off.constant_velocity_score is None and not off.prefers_constant_velocity


def test_short_history_uses_the_warmup_embedding_and_beats_constant_velocity(rng):
    t = np.arange(260) * TS
    truth = circle(t, radius=2.0, speed=2.0)
    measured = truth + rng.normal(0.0, 0.05, truth.shape)
    config = KoopmanConfig()
    errors, methods = {'koopman': [], 'cv': []}, []
    for k in range(40, 240, 10):
        history = measured[k - 29:k + 1]  # 6 s: too short for the 7-lag embedding
        result = koopman_forecast(history, 15, config)
        methods.append(result.method)
        if result.method == 'koopman':
            assert result.config.delay_lags == (0, 3, 6)
        cv = forecast(history, 15, ts=TS, method='constant_velocity')
        errors['koopman'].append(np.linalg.norm(result.positions - truth[k + 1:k + 16], axis=1))
        errors['cv'].append(np.linalg.norm(cv - truth[k + 1:k + 16], axis=1))
    assert methods.count('koopman') >= len(methods) // 2
    assert np.mean(errors['koopman']) < 0.5 * np.mean(errors['cv'])
    paper = koopman_forecast(measured[:30], 15, KoopmanConfig(preset='paper'))
    assert paper.method == 'constant_velocity' and 'insufficient' in paper.fallback_reason


def test_predictor_moves_from_warmup_to_the_full_embedding():
    t = np.arange(200) * TS
    predictor = KoopmanPredictor(KoopmanConfig())
    for time_s, position in zip(t[:30], circle(t[:30])):
        predictor.update(time_s, position)
    assert predictor.refit() and predictor.active_config.delay_lags == (0, 3, 6)
    for time_s, position in zip(t[30:], circle(t[30:])):
        predictor.update(time_s, position)
    assert predictor.refit()
    assert predictor.active_config.delay_lags[:2] in ((0, 5), (0, 10))


def test_warmup_config_takes_its_ranks_and_its_minimum_history():
    config = KoopmanConfig()
    warmup = config.for_history(config.warmup_min_samples)
    assert warmup.delay_lags == (0, 3, 6) and warmup.min_samples == config.warmup_min_samples
    assert [c.rank for c in warmup.candidates()] == list(config.warmup_ranks)
    assert config.for_history(config.min_samples) is config
    single = KoopmanConfig(warmup_ranks=(), warmup_min_samples=0).for_history(20)
    assert single.rank == config.rank and single.min_samples == 21  # the lags' own minimum
    with pytest.raises(ValueError, match='warmup_min_samples'):
        KoopmanConfig(warmup_min_samples=8)  # fewer than two snapshot pairs of lags 0, 3, 6
    with pytest.raises(ValueError, match='warmup_ranks'):
        KoopmanConfig(warmup_ranks=(-1,))
    with pytest.raises(ValueError, match='min_fit_samples'):
        KoopmanConfig(min_fit_samples=3)


def test_warmup_fits_from_its_minimum_history_and_beats_constant_velocity(rng):
    # the closed loop's fast orbit (R = 2.5 m at 1.8 m/s), seen for 2.4 .. 4 s only
    t = np.arange(400) * TS
    truth = circle(t, radius=2.5, speed=1.8)
    measured = truth + rng.normal(0.0, 0.03, truth.shape)
    config = KoopmanConfig(**ALONE)
    errors, methods = {'koopman': [], 'cv': []}, []
    for k in range(20, 380, 7):
        samples = config.warmup_min_samples + k % 9  # 12 .. 20 samples
        history = measured[k - samples + 1:k + 1]
        result = koopman_forecast(history, 15, config)
        methods.append(result.method)
        cv = forecast(history, 15, ts=TS, method='constant_velocity')
        errors['koopman'].append(np.linalg.norm(result.positions - truth[k + 1:k + 16], axis=1))
        errors['cv'].append(np.linalg.norm(cv - truth[k + 1:k + 16], axis=1))
    assert methods.count('koopman') >= 0.75 * len(methods)
    assert np.mean(errors['koopman']) < 0.5 * np.mean(errors['cv'])
    too_short = koopman_forecast(measured[:config.warmup_min_samples - 1], 15, config)
    assert too_short.method == 'constant_velocity'
    assert 'insufficient history' in too_short.fallback_reason


@pytest.mark.integration
def test_warmup_rank_3_rescues_the_unstable_rank_5_fits_of_short_histories(rng):
    t = np.arange(400) * TS
    truth = circle(t, radius=2.5, speed=1.8)
    measured = truth + rng.normal(0.0, 0.03, truth.shape)
    outcomes = {}
    for ranks in ((5,), (3, 5)):
        config = KoopmanConfig(warmup_ranks=ranks, warmup_min_samples=15)
        used, errors = 0, []
        for k in range(30, 380, 5):
            history = measured[k - 24:k + 1]  # 25 samples, 5 s: the warm-up embedding
            result = koopman_forecast(history, 15, config)
            used += result.method == 'koopman'
            errors.append(np.linalg.norm(result.positions - truth[k + 1:k + 16], axis=1))
        outcomes[ranks] = (used, float(np.sqrt(np.mean(np.square(errors)))))
    assert outcomes[(3, 5)][0] > outcomes[(5,)][0]
    assert outcomes[(3, 5)][1] < outcomes[(5,)][1]


def test_warmup_falls_through_to_its_next_rank(monkeypatch, rng):
    import koopman_nav.prediction.selection as koopman_module
    real_fit = koopman_module.fit_koopman
    history = circle(np.arange(25) * TS) + rng.normal(0.0, 0.01, (25, 3))

    def fit_failing_rank_3(smoothed, candidate):
        if candidate.rank == 3:
            raise koopman_module.FitError('test: this candidate is unusable')
        return real_fit(smoothed, candidate)

    assert koopman_forecast(history, 5, KoopmanConfig()).config.rank == 3
    monkeypatch.setattr(koopman_module, 'fit_koopman', fit_failing_rank_3)
    result = koopman_forecast(history, 5, KoopmanConfig())
    assert result.method == 'koopman' and result.config.rank == 5


def test_validation_scores_no_origin_with_a_short_past():
    history, _ = exact_case(circle, 35, 1)
    warmup = KoopmanConfig().for_history(history.shape[0])
    assert history.shape[0] - warmup.validation_steps < warmup.validation_min_samples
    unscored = select_config(history, warmup)
    assert all(score == float('inf') for score in unscored.scores)
    assert unscored.config.rank == warmup.rank and not unscored.prefers_constant_velocity
    scored = select_config(history, KoopmanConfig(validation_min_samples=0).for_history(35))
    assert all(score < 0.01 for score in scored.scores)


@pytest.mark.parametrize('refits', [True, False])
def test_warmup_predictor_refits_on_every_new_sample(rng, refits):
    t = np.arange(40) * TS
    measured = circle(t, radius=2.5, speed=1.8) + rng.normal(0.0, 0.03, (40, 3))
    config = KoopmanConfig(warmup_refit_every_sample=refits, **ALONE)
    predictor = KoopmanPredictor(config)
    for time_s, position in zip(t[:14], measured[:14]):
        predictor.update(time_s, position)
    predictor.refit()  # the node's refit, then samples arrive before the next one is due
    for time_s, position in zip(t[14:18], measured[14:18]):
        predictor.update(time_s, position)
    fresh = koopman_forecast(measured[:18], 15, config)
    assert fresh.method == 'koopman'
    matches = np.allclose(predictor.predict(15), fresh.positions, atol=1e-9)
    assert matches == refits  # without the warm-up refit, the 14-sample fit is rolled out


# --- any sample time ---------------------------------------------------------------------------

@pytest.mark.parametrize('ts', [0.05, 0.1, 0.3, 0.4, 0.7, 1.0])
def test_koopman_period_rounds_to_whole_samples(ts):
    config = KoopmanConfig(ts=ts)
    assert config.kappa_samples == max(1, round(1.0 / ts))
    assert KoopmanConfig(ts=ts, preset='paper').window_samples > 0


@pytest.mark.parametrize('preset', ['default', 'paper'])
@pytest.mark.parametrize('ts', [0.05, 0.1, 0.3, 0.4, 0.7, 1.0])
def test_any_sample_time_predicts_a_slow_circle(ts, preset):
    samples = KoopmanConfig(ts=ts, preset=preset).window_samples + 10
    t = np.arange(samples + 5) * ts
    truth = circle(t, radius=5.0, speed=0.3)
    predicted = forecast(truth[:samples], 5, ts=ts, preset=preset, savgol_window=0)
    assert predicted.shape == (5, 3)
    assert np.abs(predicted - truth[samples:]).max() < 1e-3


@pytest.mark.parametrize('ts', [0.05, 0.4, 1.0])
def test_streaming_predictor_runs_at_any_sample_time(ts):
    predictor = KoopmanPredictor(KoopmanConfig(ts=ts))
    t = np.arange(80) * ts
    for time_s, position in zip(t, line(t)):
        predictor.update(time_s, position)
    predictor.refit()
    future = line(t[-1] + ts * np.arange(1, 4))
    assert np.abs(predictor.predict(3) - future).max() < 1e-6


@pytest.mark.integration
def test_gp_honours_window_s_at_any_sample_time():
    ts = 0.4
    t = np.arange(60) * ts
    history = line(t) + np.sin(t)[:, None] * [0.3, 0.0, 0.0]
    windowed = forecast(history, 4, ts=ts, method='gp', window_s=4.0)
    assert np.allclose(windowed, forecast(history[-11:], 4, ts=ts, method='gp'))
    assert not np.allclose(windowed, forecast(history, 4, ts=ts, method='gp', window_s=20.0))


# --- online mixture of experts and calibrated radius ----------------------------------------

def _mixture(experts: int = 2, steps: int = 3, **options):
    from koopman_nav.prediction.mixture import OnlineMixture
    settings_ = {'forgetting': 0.97, 'sharpness': 5.0, 'floor_m': 1e-3, 'coverage': 0.9,
                 'window': 50, 'min_residuals': 10, 'prior_speed_m_s': 2.0}
    settings_.update(options)
    return OnlineMixture(experts, steps, TS, **settings_)


def test_mixture_weights_move_to_the_expert_that_predicted_well():
    mixture = _mixture()
    assert np.allclose(mixture.weights(), [[1.0, 0.0]] * 3)  # no evidence: the Koopman expert
    for k in range(40):
        truth = np.array([k * TS, 0.0, 0.0])
        mixture.observe(k * TS, truth)
        future = truth + TS * np.arange(1, 4)[:, None] * [1.0, 0.0, 0.0]
        experts = np.stack([future + [0.0, 0.5, 0.0], future])  # the second is exact
        mixture.record(k * TS, experts, mixture.combine(experts))
    assert np.all(mixture.weights()[:, 1] > 0.99)
    assert np.allclose(mixture.weights().sum(axis=1), 1.0)


def test_radius_is_the_conformal_quantile_of_the_residuals_and_scales_unseen_steps():
    mixture = _mixture(experts=1, steps=1, window=20)
    assert np.allclose(mixture.radius(3), 2.0 * TS * np.arange(1, 4))  # the prior
    rng = np.random.default_rng(0)
    offsets = rng.uniform(0.0, 1.0, 30)
    for k, offset in enumerate(offsets):
        mixture.record(k * TS, np.zeros((1, 1, 3)), np.zeros((1, 3)))
        mixture.observe((k + 1) * TS, np.array([offset, 0.0, 0.0]))
    kept = np.sort(offsets[-20:])
    expected = kept[int(np.ceil(21 * 0.9)) - 1]
    assert mixture.radius(5) == pytest.approx(expected * np.arange(1, 6))
    # the measurement noise is taken out of the squared quantile
    assert mixture.radius(1, noise_variance_m2=0.01)[0] == pytest.approx(
        np.sqrt(expected ** 2 - 0.03))


def test_adaptive_level_rises_after_misses():
    mixture = _mixture(experts=1, steps=1, window=20, adaptation=0.05)
    levels = []
    for k in range(40):  # residuals 0.1 m, then 1 m: the first 1-m ones miss the radius
        mixture.record(k * TS, np.zeros((1, 1, 3)), np.zeros((1, 3)))
        mixture.observe((k + 1) * TS, np.array([0.1 if k < 20 else 1.0, 0.0, 0.0]))
        levels.append(mixture.levels[0])
    assert levels[19] < 0.9  # hits lower the level
    assert max(levels[20:]) > levels[19] + 0.05  # misses raise it


def test_forecasts_carry_a_radius_and_weights():
    history, _ = exact_case(circle, 120, 1)
    result = koopman_forecast(history, 20, KoopmanConfig())
    assert result.radius.shape == (20,) and np.all(result.radius >= 0.0)
    assert result.weights.shape == (20, len(result.experts))
    assert result.experts[0] == 'koopman'
    assert np.allclose(result.weights.sum(axis=1), 1.0)
    predictor = KoopmanPredictor(KoopmanConfig())
    for k, position in enumerate(history):
        predictor.update(k * TS, position)
    predictor.refit()
    streamed = predictor.forecast(15)
    assert np.allclose(streamed.positions, predictor.predict(15))
    assert np.allclose(predictor.radius(15), streamed.radius)


def test_mixture_alone_is_the_koopman_prediction():
    history, future = exact_case(circle, 200, 15)
    result = koopman_forecast(history, 15, KoopmanConfig(savgol_window=0, **ALONE))
    assert result.experts == ('koopman',) and np.allclose(result.weights, 1.0)
    assert np.abs(result.positions - future).max() < 1e-6


@pytest.mark.parametrize('trajectory', ['circle', 'line'])
def test_radius_covers_about_the_configured_share(trajectory):
    rng = np.random.default_rng(4)
    t = np.arange(600) * TS
    truth = circle(t, radius=3.0, speed=1.5) if trajectory == 'circle' else line(t)
    measured = truth + rng.normal(0.0, 0.05, truth.shape)
    predictor = KoopmanPredictor(KoopmanConfig(coverage=0.8))
    inside = []
    for k in range(585):
        predictor.update(k * TS, measured[k])
        if k % 5 == 0:
            predictor.refit()
        result = predictor.forecast(15)
        if k >= 100:
            inside.append(np.linalg.norm(result.positions - truth[k + 1:k + 16], axis=1)
                          <= result.radius)
    assert 0.7 <= np.mean(inside) <= 0.95


@pytest.mark.integration
def test_mixture_is_never_much_worse_than_constant_velocity_on_a_noisy_line():
    rng = np.random.default_rng(5)
    t = np.arange(400) * TS
    truth = line(t)
    measured = truth + rng.normal(0.0, 0.05, truth.shape)
    errors = {'mixture': [], 'cv': []}
    for k in range(60, 380, 5):
        history = measured[max(0, k - 149):k + 1]
        errors['mixture'].append(np.linalg.norm(
            forecast(history, 15, ts=TS) - truth[k + 1:k + 16], axis=1).mean())
        errors['cv'].append(np.linalg.norm(
            forecast(history, 15, ts=TS, method='constant_velocity') - truth[k + 1:k + 16],
            axis=1).mean())
    assert np.mean(errors['mixture']) <= 1.05 * np.mean(errors['cv'])


@pytest.mark.parametrize('options, match', [
    ({'coverage': 1.0}, 'coverage'), ({'mixture_forgetting': 0.0}, 'mixture_forgetting'),
    ({'mixture_cv_windows': (1,)}, 'mixture_cv_windows'),
    ({'mixture_damping_s': (-1.0,)}, 'mixture_damping_s'),
    ({'conformal_min_residuals': 80}, 'conformal_min_residuals'),
])
def test_bad_mixture_options_raise(options, match):
    with pytest.raises(ValueError, match=match):
        KoopmanConfig(**options)


# --- the cached operators of the per-period path (issue 16) --------------------------------

def _stepwise_rollout(model, state, steps):
    """Roll out by applying the one-step affine map ``steps`` times (the reference)."""
    from koopman_nav.prediction.edmd import _rollout_map
    matrix, offset = _rollout_map(model.operator, model.lift, model.lags, model.rollout_mode)
    positions = []
    for _ in range(steps):
        state = matrix @ state + offset
        positions.append(state[:3])
    return np.array(positions) + model.origin


@pytest.mark.parametrize('options', [{}, {'rank': 0}, {'preset': 'paper'},
                                     {'preset': 'paper', 'rollout': 'shift'}],
                         ids=['reduced', 'full', 'paper', 'paper_shift'])
@pytest.mark.parametrize('steps', [1, 2, 15, 17])
def test_cached_rollout_map_is_the_stepwise_rollout(rng, options, steps):
    from koopman_nav.prediction.edmd import fit_koopman, rollout, rollout_state
    from koopman_nav.prediction.selection import smoothed_window
    config = KoopmanConfig(**options)
    history, _ = exact_case(circle, 200, 0)
    smoothed = smoothed_window(history + rng.normal(0.0, 0.02, history.shape), config)
    model = fit_koopman(smoothed, config)
    state = rollout_state(smoothed, model, config)
    expected = _stepwise_rollout(model, state, steps)
    first = rollout(model, state, steps)
    again = rollout(model, state, steps)  # from the map kept by the model
    assert np.abs(first - expected).max() < 1e-9
    assert np.array_equal(first, again)


@pytest.mark.parametrize('length, window, rows', [(151, 11, 31), (20, 11, 7), (8, 11, 7),
                                                  (5, 0, 7), (40, 21, 40)])
def test_smooth_tail_is_the_tail_of_smooth(rng, length, window, rows):
    from koopman_nav.prediction.smoothing import smooth, smooth_tail
    positions = rng.normal(size=(length, 3)).cumsum(axis=0)
    tail = smooth_tail(positions, window, 3, rows)
    assert tail.shape == (min(rows, length), 3)
    assert np.allclose(tail, smooth(positions, window, 3)[-rows:], rtol=0.0, atol=1e-12)


def test_median_and_noise_variance_match_numpy(rng):
    from koopman_nav.prediction.mixture import _high_pass, _median, noise_variance
    for size in range(1, 40):
        values = rng.normal(size=size)
        assert _median(values) == np.median(values)
    history = rng.normal(size=(50, 3)).cumsum(axis=0)
    kernel, gain = _high_pass(7, 3)
    residual = np.lib.stride_tricks.sliding_window_view(history, 7, axis=0) @ kernel
    reference = float(np.median(residual ** 2)) / (gain * 0.454936423119572)
    assert noise_variance(history, 7, 3) == pytest.approx(reference, rel=1e-12)


def test_history_resamples_exactly_while_a_gap_is_in_the_buffer():
    config = KoopmanConfig(max_gap_s=2.0)
    predictor = KoopmanPredictor(config)
    capacity = predictor._samples._capacity
    times = list(np.arange(10) * TS) + list(9 * TS + 0.6 + np.arange(capacity + 5) * TS)
    for count, t in enumerate(times, start=1):
        predictor.update(t, line(np.array([t]))[0])
        kept = np.array(times[max(0, count - capacity):count])
        grid = kept[-1] - TS * np.arange(int(np.floor((kept[-1] - kept[0]) / TS + 1e-9)), -1, -1)
        assert np.allclose(predictor.history(), line(grid), atol=1e-12)
