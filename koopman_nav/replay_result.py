"""
What a replay found: the replayed commands against the recorded ones, and its report.

:class:`ReplayResult` (the comparison, the ``--json`` object), :func:`format_result` (the
printed report) and :func:`write_csv` (one row per command); :mod:`koopman_nav.replay` makes
them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from koopman_nav import recording
import numpy as np
from numpy.typing import NDArray

AXES = ('x', 'y', 'z')
AGREEMENT_M_S = 1e-3  # [m/s] a replayed command this close to a recorded one agrees


@dataclass
class ReplayResult:
    """
    What :func:`replay` found.

    ``recorded`` and ``replayed`` are (N, 3) [m/s], one row per recorded command (or per scan
    without them); ``active`` (N,) whether the replay ran a control step there (False: stale
    inputs, zero command); ``times_s`` (N,) log times [s] from the file's first message.
    """

    path: Path
    topics: dict[str, str | None]
    times_s: NDArray[np.float64]
    recorded: NDArray[np.float64] | None
    replayed: NDArray[np.float64]
    active: NDArray[np.bool_]
    counts: dict[str, int] = field(default_factory=dict)
    goal: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    complete: bool = True  # False: the file has no summary (the recording was cut off)

    def comparison(self) -> dict[str, Any]:
        """
        Return the RMSE and largest |difference| per axis [m/s], and the counts.

        Over the commands where a step ran; also the largest difference norm.
        """
        result: dict[str, Any] = {'commands': int(self.replayed.shape[0]),
                                  'compared': int(self.active.sum()),
                                  'stale': int((~self.active).sum())}
        if self.recorded is None or not self.active.any():
            return result
        diff = self.replayed[self.active] - self.recorded[self.active]
        result['rmse_m_s'] = dict(zip(AXES, np.sqrt(np.mean(diff ** 2, axis=0)).tolist()))
        result['max_abs_m_s'] = dict(zip(AXES, np.abs(diff).max(axis=0).tolist()))
        norms = np.linalg.norm(diff, axis=1)
        result['max_norm_m_s'] = float(norms.max())
        result['max_norm_time_s'] = float(self.times_s[self.active][int(np.argmax(norms))])
        result['rmse_norm_m_s'] = float(np.sqrt(np.mean(norms ** 2)))
        result['median_norm_m_s'] = float(np.median(norms))
        result['within_agreement'] = int(np.count_nonzero(norms <= AGREEMENT_M_S))
        stale_recorded = self.recorded[~self.active]
        result['stale_recorded_nonzero'] = int(np.count_nonzero(
            np.linalg.norm(stale_recorded, axis=1) > 1e-9)) if stale_recorded.size else 0
        return result

    def summary(self) -> dict[str, Any]:
        """Return the JSON object ``--json`` writes."""
        return {'file': str(self.path), 'complete': self.complete, 'topics': self.topics,
                'counts': self.counts,
                'goal': self.goal.tolist(), **self.comparison()}


def format_result(result: ReplayResult) -> list[str]:
    """Return the printed report: inputs, then the per-axis table."""
    counts, topics = result.counts, result.topics
    lines = [f'replay of {result.path}' + ('' if result.complete else
                                           ' (no summary: read up to its last complete chunk)'),
             f"  {topics['lidar']}: {counts['scans']} clouds ({counts['scans_processed']} "
             f"processed, {counts['scans_skipped']} skipped, "
             f"{counts['scans_not_detected_by_node']} the graph's perception skipped), "
             f"{counts['detections']} detections",
             f"  {topics['odom']}: {counts['odometry']} odometry messages",
             f'  goal: {np.array2string(result.goal, precision=2)}; replayed plans that fell '
             f"back: {counts['fallbacks']}"]
    data = result.comparison()
    if result.recorded is None:
        lines.append(f"  no {recording.CMD_TOPIC} recorded: {data['commands']} commands "
                     'replayed (one per cloud), nothing to compare')
        return lines
    lines.append(f"  {topics['cmd']}: {data['commands']} recorded commands, {data['compared']} "
                 f"compared, {data['stale']} with stale inputs (replayed as zero; "
                 f"{data.get('stale_recorded_nonzero', 0)} recorded non-zero)")
    if 'rmse_m_s' not in data:
        lines.append('  no command to compare')
        return lines
    lines.append('')
    lines.append(f"{'axis':<6}{'RMSE [m/s]':>14}{'max |diff| [m/s]':>20}")
    for axis in AXES:
        lines.append(f"{axis:<6}{data['rmse_m_s'][axis]:>14.5f}{data['max_abs_m_s'][axis]:>20.5f}")
    lines.append(f"{'norm':<6}{data['rmse_norm_m_s']:>14.5f}{data['max_norm_m_s']:>20.5f}"
                 f"   (largest at t = {data['max_norm_time_s']:.1f} s)")
    lines.append('')
    lines.append(f"{data['within_agreement']} of {data['compared']} commands within "
                 f"{AGREEMENT_M_S} m/s (median difference {data['median_norm_m_s']:.2e} m/s); "
                 f"inputs read off the node's plan: odometry {counts['odometry_from_plan']}, "
                 f"tracks {counts['tracks_from_markers']} (the rest aligned by log time)")
    return lines


def write_csv(result: ReplayResult, path: str | Path) -> None:
    """One row per command: t_s, compared (1/0), recorded x y z, replayed x y z [m/s]."""
    recorded = (result.recorded if result.recorded is not None
                else np.full_like(result.replayed, np.nan))
    header = 't_s,compared,recorded_x,recorded_y,recorded_z,replayed_x,replayed_y,replayed_z'
    rows = np.column_stack([result.times_s, result.active.astype(float), recorded,
                            result.replayed])
    np.savetxt(path, rows, delimiter=',', header=header, comments='', fmt='%.9g')
