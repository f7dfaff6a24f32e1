"""
Why tracks are young: every track the tracker creates, and why, over Monte Carlo missions.

``python -m koopman_nav.bench.track_identity --count N --seed S [--predictor P] [--params FILE]
[--json FILE]``

Flies missions of :mod:`koopman_nav.bench.monte_carlo` in this process with a tracker that
records its updates (:class:`RecordingTracker`), matches every track to the true obstacle it
follows, and sorts each new track of a true obstacle by why it was created: the obstacle's first
track (``first``, legitimately young), a second track while one follows it (``duplicate``), a
resumed track of an obstacle whose track was deleted (``recreated``, with the cause of that
deletion: ``out_of_view``, ``occluded``, ``merged``, ``gate_miss``, ``undetected`` at the scans
its old track missed), a new track of a clutter detection (``clutter``). It prints the counts,
the gap and the distance between the old track's constant-velocity prediction and the new
track's first detection (what a re-identification gate must cover), and the prediction error
by track age (:func:`koopman_nav.evaluator.metrics.prediction_by_age`) pooled over the runs.
docs/design/tracking.md has the figures.
"""

from __future__ import annotations

import argparse
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
import json
from pathlib import Path
import sys
from typing import Any

from koopman_nav.bench.missions import generate_mission
from koopman_nav.bench.monte_carlo import DEFAULT_PARAMETERS
from koopman_nav.bench.monte_carlo_summary import pool_age_figures
from koopman_nav.evaluate import evaluate, load_configs, MATCH_GATE_M
from koopman_nav.evaluator.metrics import YOUNG_SAMPLES
from koopman_nav.sim import Scenario
from koopman_nav.tracking import Tracker, TrackStatus
from koopman_nav.tracking.visibility import occluded, out_of_view
import numpy as np
from numpy.typing import NDArray

MERGE_SLACK_M = 0.3  # [m] a detection within truth radius + this covers a true obstacle
SOLVER_BUDGET_S = 10.0  # [s] the solver's budget lifted, as the Monte Carlo runner does
PERCENTILES = (50.0, 90.0, 100.0)  # [%] of the gaps and distances printed


@dataclass
class ScanRecord:
    """One tracker update: its input, the live tracks before and after."""

    t: float
    centres: NDArray[np.float64]
    radii: NDArray[np.float64]
    position: NDArray[np.float64] | None
    orientation: NDArray[np.float64] | None
    before: dict[int, dict[str, Any]]
    after: dict[int, dict[str, Any]]


class RecordingTracker(Tracker):
    """A :class:`Tracker` that keeps a :class:`ScanRecord` of every accepted update."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.records: list[ScanRecord] = []

    def _states(self, t: float) -> dict[int, dict[str, Any]]:
        return {s.track_id: {'status': s.status, 'last_seen_s': s.last_seen_s,
                             'smoothed': s.smoothed[-1].copy() if len(s.smoothed) else None,
                             'velocity': s.velocity.copy(),
                             'position': s.samples[-1] if s.samples else None,
                             'radius': s.radius() if s.radii else None,
                             'samples': len(s.samples)} for s in self._tracks}

    def update(self, t: float, detections: Any, sensor_position: Any = None,
               sensor_orientation: Any = None) -> Any:
        """Update as the tracker does, and record it."""
        updates = self.stats.updates
        before = self._states(t)
        tracks = super().update(t, detections, sensor_position, sensor_orientation)
        if self.stats.updates > updates:
            self.records.append(ScanRecord(
                float(t), np.asarray(detections.centres, dtype=float).reshape(-1, 3),
                np.asarray(detections.radii, dtype=float).reshape(-1),
                None if sensor_position is None else np.asarray(sensor_position, float),
                None if sensor_orientation is None else np.asarray(sensor_orientation, float),
                before, self._states(t)))
        return tracks


def _miss_cause(record: ScanRecord, truth: NDArray[np.float64], radii: NDArray[np.float64],
                obstacle: int, config: Any) -> str:
    """Why a track of ``obstacle`` was missed at this scan (see the module docstring)."""
    centre, radius = truth[obstacle], radii[obstacle]
    if record.position is not None:
        orientation = record.orientation if record.orientation is not None else (0, 0, 0, 1)
        if out_of_view(centre[None], [radius], record.position, orientation,
                       config.sensor_vertical_fov_deg, config.sensor_min_range_m,
                       config.sensor_max_range_m)[0]:
            return 'out_of_view'
    if record.centres.shape[0]:
        gaps = np.linalg.norm(record.centres - centre, axis=1)
        covering = np.flatnonzero(gaps <= radius + record.radii + MERGE_SLACK_M)
        for index in covering:
            others = np.linalg.norm(truth - record.centres[index], axis=1) <= (
                radii + record.radii[index] + MERGE_SLACK_M)
            others[obstacle] = False
            if others.any():
                return 'merged'
        if covering.size:
            return 'gate_miss'
        if record.position is not None and occluded(centre[None], [radius], record.position,
                                                    record.centres, record.radii)[0]:
            return 'occluded'
    return 'undetected'


@dataclass
class _Analysis:
    """What :func:`analyse` accumulates over one run's records."""

    truth_centres: NDArray[np.float64]
    truth_radii: NDArray[np.float64]
    ts: float
    config: Any
    causes: Counter[str] = field(default_factory=Counter)
    confirmed: Counter[str] = field(default_factory=Counter)  # new tracks confirmed, by cause
    switches: Counter[str] = field(default_factory=Counter)  # hits nearest another obstacle
    recreations: list[dict[str, Any]] = field(default_factory=list)
    cause_of: dict[int, str] = field(default_factory=dict)  # id -> cause, until confirmed
    cause_by_id: dict[int, str] = field(default_factory=dict)  # id -> cause
    owner: dict[int, int] = field(default_factory=dict)  # track id -> true obstacle
    confirmed_of: dict[int, list[int]] = field(default_factory=dict)  # obstacle -> its ids
    misses: dict[int, list[ScanRecord]] = field(default_factory=dict)  # id -> scans missed
    last_state: dict[int, dict[str, Any]] = field(default_factory=dict)

    def truth_at(self, t: float) -> NDArray[np.float64]:
        """Return the true centres (M, 3) [m] at the period of scan time ``t``."""
        return self.truth_centres[min(int(round(t / self.ts)), self.truth_centres.shape[0] - 1)]

    def scan(self, record: ScanRecord) -> None:
        """Account one scan."""
        truth = self.truth_at(record.t)
        for track_id, state in record.after.items():
            seen = state['last_seen_s'] == record.t
            if seen and state['position'] is not None and truth.shape[0]:
                gap = np.linalg.norm(truth - state['position'], axis=1)
                if gap.min() <= MATCH_GATE_M:
                    nearest = int(np.argmin(gap))
                    if self.owner.get(track_id, nearest) != nearest:
                        self.switches['resumed' if track_id not in record.before
                                      else 'live'] += 1
                    self.owner[track_id] = nearest
            if not seen and state['status'] is not TrackStatus.TENTATIVE:
                self.misses.setdefault(track_id, []).append(record)
            if track_id not in record.before and track_id not in self.last_state:
                self.cause_of[track_id] = self.new_cause(record, track_id, state, truth)
                self.cause_by_id[track_id] = self.cause_of[track_id]
                self.causes[self.cause_of[track_id]] += 1
            if state['status'] is not TrackStatus.TENTATIVE:
                if track_id in self.cause_of:
                    self.confirmed[self.cause_of.pop(track_id)] += 1
                if track_id in self.owner:
                    tracks = self.confirmed_of.setdefault(self.owner[track_id], [])
                    if track_id not in tracks:
                        tracks.append(track_id)
            self.last_state[track_id] = {**state, 't': record.t}

    def new_cause(self, record: ScanRecord, track_id: int, state: dict[str, Any],
                  truth: NDArray[np.float64]) -> str:
        """Return the cause of one new track (see the module docstring)."""
        if state['position'] is None or not truth.shape[0]:
            return 'clutter'
        gap = np.linalg.norm(truth - state['position'], axis=1)
        if gap.min() > MATCH_GATE_M:
            return 'clutter'
        obstacle = int(np.argmin(gap))
        previous = self.confirmed_of.get(obstacle, [])
        if not previous:
            return 'first'
        live = record.after
        others = [other for other in previous if other in live and other != track_id
                  and live[other]['status'] is not TrackStatus.TENTATIVE]
        if others:  # split: the other track took a detection of this scan too; else a gate miss
            hit = any(live[other]['last_seen_s'] == record.t for other in others)
            return 'duplicate/split' if hit else 'duplicate/gate_miss'
        old = self.last_state[previous[-1]]
        if old['smoothed'] is not None and old['radius'] is not None:
            elapsed = record.t - old['last_seen_s']
            predicted = old['smoothed'] + old['velocity'] * elapsed  # constant velocity
            self.recreations.append({
                'gap_s': elapsed, 'cv_m': float(np.linalg.norm(predicted - state['position'])),
                'held_m': float(np.linalg.norm(old['smoothed'] - state['position'])),
                'speed_m_s': float(np.linalg.norm(old['velocity'])),
                'radius_change_m': abs(state['radius'] - old['radius']),
                'last_m': old['smoothed'].tolist(), 'velocity_m_s': old['velocity'].tolist(),
                'new_m': np.asarray(state['position']).tolist()})
        misses = self.misses.get(previous[-1], [])
        if not misses:
            return 'recreated/unknown'
        cause = Counter(_miss_cause(m, self.truth_at(m.t), self.truth_radii, obstacle,
                                    self.config) for m in misses)
        return 'recreated/' + cause.most_common(1)[0][0]


def analyse(tracker: RecordingTracker, truth_centres: NDArray[np.float64],
            truth_radii: NDArray[np.float64], ts: float) -> _Analysis:
    """Sort the tracks ``tracker`` created by cause; the gaps and distances of re-creations."""
    analysis = _Analysis(truth_centres, truth_radii, ts, tracker.config)
    for record in tracker.records:
        analysis.scan(record)
    return analysis


def _spread(values: Sequence[float]) -> dict[str, float] | None:
    """Return the :data:`PERCENTILES` of ``values`` (None without any)."""
    if not values:
        return None
    return {f'p{p:g}': float(v) for p, v in zip(PERCENTILES, np.percentile(values, PERCENTILES))}


def run(count: int, seed: int, predictor: str, params: str) -> dict[str, Any]:
    """Fly ``count`` missions of ``seed`` and pool the causes and the age figures."""
    configs = load_configs(params)
    configs = replace(configs, mpc=replace(configs.mpc, time_limit_s=SOLVER_BUDGET_S))
    causes: Counter[str] = Counter()
    confirmed: Counter[str] = Counter()
    switches: Counter[str] = Counter()
    recreations: list[dict[str, Any]] = []
    ages, resumed, fragments, predicted = [], 0, 0, 0
    young: Counter[str] = Counter()  # predictions from tracks < YOUNG_SAMPLES, by track cause
    for index in range(count):
        scenario = Scenario.from_dict(generate_mission(seed, index),
                                      lidar_defaults=configs.lidar)
        tracker = RecordingTracker(configs.tracking)
        evaluation = evaluate(scenario, predictor=predictor, configs=configs, tracker=tracker)
        result = analyse(tracker, np.asarray(evaluation.log.truth_centres),
                         np.asarray(evaluation.log.truth_radii), scenario.ts)
        causes.update(result.causes)
        confirmed.update(result.confirmed)
        switches.update(result.switches)
        recreations += result.recreations
        ages.append(evaluation.metrics['prediction_by_age'])
        log = evaluation.log
        for predictions, samples in zip(log.predictions, log.prediction_samples):
            for prediction, length in zip(predictions, samples):
                if length is not None and length < YOUNG_SAMPLES:
                    young[result.cause_by_id.get(prediction.track_id, 'unknown')] += 1
                predicted += 1
        resumed += tracker.stats.tracks_reidentified
        fragments += tracker.stats.fragments
        print(f'[{index + 1}/{count}] confirmed {dict(confirmed)} switches {dict(switches)}',
              file=sys.stderr, flush=True)
    return {'missions': count, 'seed': seed, 'predictor': predictor,
            'causes': dict(sorted(causes.items())),
            'confirmed_by_cause': dict(sorted(confirmed.items())),
            'identity_switches': dict(sorted(switches.items())), 'reidentified': resumed,
            'fragments': fragments, 'predictions': predicted,
            'young_predictions_by_cause': dict(sorted(young.items())),
            **{f'recreation_{key}': _spread([r[key] for r in recreations]) for key in
               ('gap_s', 'cv_m', 'held_m', 'speed_m_s', 'radius_change_m')},
            'recreations': recreations, 'prediction_by_age': pool_age_figures(ages)}


def main(argv: list[str] | None = None) -> int:
    """Command line: print the JSON object of :func:`run`."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[1])
    parser.add_argument('--count', type=int, default=100)
    parser.add_argument('--seed', type=int, default=12)
    parser.add_argument('--predictor', default='koopman')
    parser.add_argument('--params', default=str(DEFAULT_PARAMETERS))
    parser.add_argument('--json', metavar='FILE')
    args = parser.parse_args(argv)
    result = run(args.count, args.seed, args.predictor, args.params)
    text = json.dumps(result, indent=1)
    print(text)
    if args.json:
        Path(args.json).write_text(text + '\n', encoding='utf-8')
    return 0


if __name__ == '__main__':
    sys.exit(main())
