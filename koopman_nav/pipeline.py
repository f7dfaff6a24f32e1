"""
The per-period logic of the ``koopman_mpc`` node, shared with the headless evaluator; no rclpy.

Every control period Ts the node (and :mod:`koopman_nav.evaluate`, which must agree with it)
does the same three things, and this module is the one place that does them:

1. :class:`ObstaclePredictors` keeps one :class:`~koopman_nav.prediction.KoopmanPredictor` per
   track id, feeds it the samples of the track's history that it has not seen yet, refits it
   every T_kappa (``KoopmanConfig.koopman_period_s``, the paper's 1 s) and forgets it when its
   track is deleted by the tracker;
2. it predicts every confirmed track (confirmed or coasting, what the tracker publishes) over
   the MPC horizon: positions (H + 1, 3) at t, t + Ts, ..., t + H Ts, with the track's radius;
3. :class:`ControlStep` hands these predictions to :class:`~koopman_nav.mpc.MpcPlanner` with the
   UAV state and the goal, and returns the plan (whose command is always finite and within
   +-v_max) together with the predictions it was planned against.

The choices, documented where they are made:

- What is fed to the predictor (``PipelineConfig.feed``): 'smoothed', the tracker's
  Savitzky-Golay history (the paper's buffer H of eq. EQ_vect_hist, what the node receives on
  ``/obstacles/tracks``), or 'raw', the tracker's unsmoothed history (the predictor smooths it
  again with its own, online-selected window). Only samples newer than the last one fed are
  appended, so each sample is the tracker's estimate at the time it was first published; the
  samples the tracker interpolates over a gap of missed scans are fed once the track is seen
  again.
- Time alignment: the predictor's samples lie on the track's grid (first detection + j Ts), and
  the newest may be older than now when the track coasts (missed scans). The prediction is then
  rolled out over the lag as well and the horizon starts at the sample nearest to now, so
  ``positions[mu]`` is always the obstacle at t + mu Ts; with no lag it is
  [newest position, predict(H)].
- ``predictor``: 'koopman' (the paper), 'gp' (the Gaussian-process baseline of Olcay et al.,
  refitted every period on the track's history), 'constant_velocity' (a line fit of the newest
  ``KoopmanConfig.fallback_window`` samples, speed capped at ``max_speed_m_s``) and 'static'
  (the newest position held over the horizon: an MPC that treats obstacles as still).
- A prediction that is not finite (it never should be: every predictor guards its output) is
  replaced by the static one and counted, so the planner always gets a valid obstacle.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
import math
import time

from koopman_nav.mpc import MpcConfig, MpcPlanner, ObstaclePrediction, Plan
from koopman_nav.parameters import config_options
from koopman_nav.prediction import forecast, KoopmanConfig, KoopmanPredictor
from koopman_nav.prediction.baselines import constant_velocity_forecast
from koopman_nav.tracking import Track
from koopman_nav.validation import integer, non_negative, one_of
import numpy as np
from numpy.typing import ArrayLike, NDArray

PREDICTORS = ('koopman', 'gp', 'constant_velocity', 'static')
FEEDS = ('smoothed', 'raw')
# Two times closer than this fraction of Ts are the same grid sample (the tracker's grid and
# the scan stamps are both multiples of Ts up to rounding).
SAME_SAMPLE_FRACTION = 0.25


@dataclass(frozen=True)
class PipelineConfig:
    """
    Options of the control step that are not the predictor's or the planner's own.

    Attributes
    ----------
    predictor: 'koopman', 'gp', 'constant_velocity' or 'static' (see the module docstring).
    feed: 'smoothed' (the tracker's Savitzky-Golay history) or 'raw' (its unsmoothed history),
        the samples fed to the predictors.
    uncertainty_margin: the Koopman predictor's calibrated radius per step, times this, is
        kept from each obstacle on top of R + R_i + delta (0: off) [-].

    """

    predictor: str = 'koopman'
    feed: str = 'smoothed'
    uncertainty_margin: float = 0.5

    def __post_init__(self) -> None:
        object.__setattr__(self, 'uncertainty_margin', non_negative(
            self.uncertainty_margin, 'uncertainty_margin'))
        one_of(self.predictor, 'predictor', PREDICTORS)
        one_of(self.feed, 'feed', FEEDS)

    @classmethod
    def from_parameters(cls, parameters: Mapping[str, object], prefix: str = 'pipeline'
                        ) -> 'PipelineConfig':
        """
        Build a config from flat ROS-style parameters, e.g. {'pipeline.predictor': 'gp'}.

        Names absent keep their defaults, unknown names under ``prefix`` raise ValueError.
        """
        return cls(**config_options(parameters, prefix, (f.name for f in fields(cls)),
                                    'pipeline option'))


@dataclass(frozen=True)
class TrackPrediction:
    """
    One confirmed track predicted over the horizon.

    Attributes
    ----------
    track_id: the tracker's id.
    positions: (H + 1, 3) predicted centres [m, map] at t + mu Ts, mu = 0..H.
    radius: the track's radius [m].
    fallback_reason: why the Koopman predictor fell back (None when it did not, and for the
        other predictors).
    uncertainty_m: (H + 1,) extra distance per step the planner keeps [m] (the calibrated
        radius times ``uncertainty_margin``), or None.
    prediction_radius_m: (H + 1,) the predictor's calibrated radius per step [m]: the true
        centre lies within it of ``positions`` at the configured coverage (0 at mu = 0), or
        None for predictors without one.

    """

    track_id: int
    positions: NDArray[np.float64]
    radius: float
    fallback_reason: str | None = None
    uncertainty_m: NDArray[np.float64] | None = None
    prediction_radius_m: NDArray[np.float64] | None = None

    def obstacle(self) -> ObstaclePrediction:
        """Return the planner's view of this prediction (the default safety margin)."""
        return ObstaclePrediction(self.positions, self.radius, uncertainty_m=self.uncertainty_m)


@dataclass
class _TrackState:
    """What :class:`ObstaclePredictors` keeps per track id."""

    predictor: KoopmanPredictor
    last_fed_s: float = -math.inf
    last_refit_s: float = -math.inf


class ObstaclePredictors:
    """
    One predictor per track id, refitted every T_kappa, predicting over the MPC horizon.

    Args:
    ----
    horizon_steps: H, the steps predicted after the current instant.
    config: the Koopman predictor's parameters; its ``ts`` is the sampling period Ts [s] of
        the tracks and of the predictions, and its ``koopman_period_s`` the refit period.
    pipeline: the predictor choice and the feed (default: PipelineConfig()).

    """

    def __init__(self, horizon_steps: int, config: KoopmanConfig | None = None,
                 pipeline: PipelineConfig | None = None) -> None:
        self.horizon_steps = integer(horizon_steps, 'horizon_steps', 1)
        self.config = config or KoopmanConfig()
        self.pipeline = pipeline or PipelineConfig()
        self.ts = self.config.ts
        self._states: dict[int, _TrackState] = {}
        self.refits = 0
        self.nonfinite_predictions = 0

    @property
    def track_ids(self) -> list[int]:
        """Return the ids that currently have a predictor, ascending."""
        return sorted(self._states)

    def predictor(self, track_id: int) -> KoopmanPredictor:
        """Return the Koopman predictor of ``track_id`` (KeyError when the id has none)."""
        return self._states[track_id].predictor

    def update(self, t: float, tracks: Sequence[Track]) -> None:
        """
        Feed the tracks' new samples, refit the due predictors, drop vanished ids.

        Args:
        ----
        t: the current time [s] (the scan time the tracks were updated at).
        tracks: every live track (tentative ones too: their history starts the predictor's).

        """
        live = {track.track_id for track in tracks}
        for track_id in [i for i in self._states if i not in live]:
            del self._states[track_id]
        for track in tracks:
            state = self._states.get(track.track_id)
            if state is None:
                state = self._states[track.track_id] = _TrackState(
                    KoopmanPredictor(self.config))
            samples = track.positions if self.pipeline.feed == 'smoothed' else (
                track.raw_positions)
            newer = track.times_s > state.last_fed_s + SAME_SAMPLE_FRACTION * self.ts
            for time_s, position in zip(track.times_s[newer], samples[newer]):
                state.predictor.update(float(time_s), position)
                state.last_fed_s = float(time_s)
            if self.pipeline.predictor == 'koopman' and (
                    t - state.last_refit_s >= self.config.koopman_period_s
                    - SAME_SAMPLE_FRACTION * self.ts):
                state.predictor.refit()
                state.last_refit_s = float(t)
                self.refits += 1

    def predict(self, t: float, tracks: Sequence[Track]) -> list[TrackPrediction]:
        """
        Predict the confirmed tracks at t + mu Ts, mu = 0..H.

        Call :meth:`update` with the same tracks first.

        Returns
        -------
        One :class:`TrackPrediction` per confirmed track, in the order of ``tracks``.

        """
        predictions = []
        for track in tracks:
            if not track.confirmed or track.track_id not in self._states:
                continue
            state = self._states[track.track_id]
            history = state.predictor.history()
            lag = max(0, int(round((t - state.last_fed_s) / self.ts)))
            steps = self.horizon_steps + lag
            reason = None
            method = self.pipeline.predictor
            radius = None
            if method == 'koopman':
                koopman = state.predictor.forecast(steps)  # the positions and their radius
                future, radius = koopman.positions, koopman.radius
                reason = state.predictor.fallback_reason
            elif method == 'constant_velocity':
                future = constant_velocity_forecast(
                    history, steps, self.ts, window=self.config.fallback_window,
                    max_speed_m_s=self.config.max_speed_m_s)
            elif method == 'gp':
                future = forecast(history, steps, ts=self.ts, method='gp')
            else:
                future = np.repeat(history[-1:], steps, axis=0)
            rollout = np.concatenate((history[-1:], future))[lag:lag + self.horizon_steps + 1]
            if not np.isfinite(rollout).all():
                self.nonfinite_predictions += 1
                rollout = np.repeat(history[-1:], self.horizon_steps + 1, axis=0)
            uncertainty = widths = None
            if radius is not None:
                widths = np.concatenate([[0.0], radius])[lag:lag + self.horizon_steps + 1]
                widths = widths if np.isfinite(widths).all() else None
            if widths is not None and self.pipeline.uncertainty_margin > 0.0:
                uncertainty = self.pipeline.uncertainty_margin * widths
            predictions.append(TrackPrediction(track.track_id, rollout, float(track.radius),
                                               reason, uncertainty, widths))
        return predictions


@dataclass(frozen=True)
class ControlOutput:
    """
    The result of one :meth:`ControlStep.step`.

    Attributes
    ----------
    plan: the MPC plan; ``plan.command`` (3,) [m/s, map] is the velocity reference to send.
    predictions: the predictions the plan avoids, one per confirmed track.
    stage_times_s: {'prediction': feeding, refitting and rolling out the predictors,
        'qp': the planner's plan() (its QP and what surrounds it)} [s, wall].

    """

    plan: Plan
    predictions: list[TrackPrediction] = field(default_factory=list)
    stage_times_s: dict[str, float] = field(default_factory=dict)

    @property
    def command(self) -> NDArray[np.float64]:
        """(3,) velocity reference [m/s, map], finite and within +-v_max."""
        return self.plan.command


class ControlStep:
    """
    Tracks, UAV state and goal in, the velocity reference out: the node's timer callback.

    Args:
    ----
    mpc: the planner's parameters (default: MpcConfig()).
    prediction: the Koopman predictor's parameters (default: KoopmanConfig() at the planner's
        Ts). Its ``ts`` must equal the planner's: the predictions are the planner's horizon.
    pipeline: the predictor choice and the feed (default: PipelineConfig()).

    """

    def __init__(self, mpc: MpcConfig | None = None, prediction: KoopmanConfig | None = None,
                 pipeline: PipelineConfig | None = None) -> None:
        mpc = mpc or MpcConfig()
        prediction = prediction or KoopmanConfig(ts=mpc.ts)
        if not math.isclose(prediction.ts, mpc.ts):
            raise ValueError(f'prediction.ts ({prediction.ts} s) must equal mpc.ts '
                             f"({mpc.ts} s): the predictions are sampled at the planner's Ts")
        self.planner = MpcPlanner(mpc)
        self.predictors = ObstaclePredictors(mpc.horizon_steps, prediction, pipeline)

    @property
    def config(self) -> MpcConfig:
        """Return the planner's parameters."""
        return self.planner.config

    def step(self, t: float, position: ArrayLike, velocity: ArrayLike, goal: ArrayLike,
             tracks: Sequence[Track]) -> ControlOutput:
        """
        One control period.

        Args:
        ----
        t: the current time [s] (the time of the tracks' last update).
        position: (3,) UAV position [m, map].
        velocity: (3,) UAV velocity [m/s, map].
        goal: (3,) goal position [m, map].
        tracks: the tracker's live tracks.

        Returns
        -------
        The plan and the predictions it avoids; see :class:`ControlOutput`.

        """
        start = time.perf_counter()
        self.predictors.update(t, tracks)
        predictions = self.predictors.predict(t, tracks)
        predicted = time.perf_counter()
        state = np.concatenate([np.asarray(position, dtype=np.float64).reshape(3),
                                np.asarray(velocity, dtype=np.float64).reshape(3)])
        plan = self.planner.plan(state, goal, [p.obstacle() for p in predictions])
        return ControlOutput(plan, predictions, {'prediction': predicted - start,
                                                 'qp': time.perf_counter() - predicted})
