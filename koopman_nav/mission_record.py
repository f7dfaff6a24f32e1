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

from koopman_nav.mpc import MpcConfig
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
                   directory: str | Path, mpc: MpcConfig | None = None) -> list[Path]:
    """
    Draw the mission figures of a ``--record``: 3D path, clearance, top view with predictions.

    ``mpc`` is the planner config the mission flew with (the safety-margin line follows it);
    None uses the defaults. ValueError when the record holds no mission report with obstacles.
    """
    from koopman_nav.figures import recorded_mission_figures

    rows = [row for row in record if row.get('obstacles')]
    if not rows:
        raise ValueError('the record holds no mission report with obstacles')
    count = min(len(row['obstacles']) for row in rows)
    return recorded_mission_figures(
        directory, times_s=[row['time_s'] for row in rows[:-1]],
        positions=np.array([row['position'] for row in rows], dtype=np.float64),
        obstacles=np.array([row['obstacles'][:count] for row in rows], dtype=np.float64),
        predicted_paths=[[np.asarray(path, dtype=np.float64)
                          for path in row['predictions'] or [] if len(path) > 1]
                         for row in rows[:-1]],
        scenario=scenario, mpc=mpc if mpc is not None else MpcConfig())
