"""
The launcher's mission record: the rows of a ``--record`` file and the figures drawn from it.

A JSON-lines record holds one object per mission report; an MCAP recording gives the same rows
(:func:`koopman_nav.nodes.mcap_io.mission_rows`).
"""

from __future__ import annotations

from collections.abc import Sequence
import json
from pathlib import Path
from typing import Any

from koopman_nav.sim import Scenario
import numpy as np


def read_record(path: str | Path) -> list[dict[str, Any]]:
    """
    Return the lines of a ``--record`` file as dicts (a truncated last line is skipped).

    Of an ``.mcap``, the same rows from its recorded topics.
    """
    if Path(path).suffix == '.mcap':
        from koopman_nav.nodes.mcap_io import mission_rows
        return mission_rows(path)
    rows = []
    for line in Path(path).read_text(encoding='utf-8').splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


def record_figures(record: Sequence[dict[str, Any]], scenario: Scenario,
                   directory: str | Path) -> list[Path]:
    """
    Draw the mission figures of a ``--record`` through the evaluator's plotting.

    3D trajectory, distance to the nearest obstacle, top view with predicted paths.
    """
    from koopman_nav.evaluate import Evaluation, LoopConfigs, RunLog, write_plots
    from koopman_nav.pipeline import TrackPrediction

    rows = [row for row in record if row.get('obstacles')]
    if not rows:
        raise ValueError('the record holds no mission report with obstacles')
    count = min(len(row['obstacles']) for row in rows)
    log = RunLog(truth_radii=np.array([o[3] for o in rows[0]['obstacles'][:count]]))
    for row in rows:
        obstacles = np.asarray(row['obstacles'][:count], dtype=np.float64)
        position = np.asarray(row['position'], dtype=np.float64)
        log.positions.append(position)
        log.truth_centres.append(obstacles[:, :3])
        log.clearances.append(np.linalg.norm(obstacles[:, :3] - position, axis=1)
                              - obstacles[:, 3] - scenario.uav.radius)
    for row in rows[:-1]:
        log.times_s.append(row['time_s'])
        log.predictions.append([TrackPrediction(index, np.asarray(path, dtype=np.float64), 0.0)
                                for index, path in enumerate(row['predictions'] or [])
                                if len(path) > 1])
    evaluation = Evaluation(metrics={}, log=log, scenario=scenario, configs=LoopConfigs(),
                            seed=scenario.seed or 0)
    return write_plots(evaluation, directory)
