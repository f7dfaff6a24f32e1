"""The simulator's mission status <-> std_msgs/String (one JSON object)."""

from __future__ import annotations

import json
import math

from koopman_nav.sim.world import MISSION_OUTCOMES, MissionStatus
import numpy as np
from std_msgs.msg import String


def mission_to_msg(status: MissionStatus) -> String:
    """
    Return the simulator's mission status as a std_msgs/String holding one JSON object.

    Keys: time_s, outcome, distance_to_goal_m, clearance_m, min_clearance_m (null when there is
    no obstacle), collisions, position [x, y z]. JSON keeps ``ros2 topic echo`` readable and
    needs no custom message package.
    """
    def finite_or_none(value: float) -> float | None:
        return float(value) if math.isfinite(value) else None

    return String(data=json.dumps({
        'time_s': float(status.time_s), 'outcome': status.outcome,
        'distance_to_goal_m': float(status.distance_to_goal_m),
        'clearance_m': finite_or_none(status.clearance_m),
        'min_clearance_m': finite_or_none(status.min_clearance_m),
        'collisions': int(status.collisions),
        'position': [float(c) for c in status.position]}))


def mission_from_msg(msg: String) -> MissionStatus:
    """Return the MissionStatus of :func:`mission_to_msg`; ValueError naming what is wrong."""
    try:
        data = json.loads(msg.data)
        status = MissionStatus(
            time_s=float(data['time_s']), outcome=str(data['outcome']),
            distance_to_goal_m=float(data['distance_to_goal_m']),
            clearance_m=math.inf if data['clearance_m'] is None else float(data['clearance_m']),
            min_clearance_m=(math.inf if data['min_clearance_m'] is None
                             else float(data['min_clearance_m'])),
            collisions=int(data['collisions']),
            position=np.array(data['position'], dtype=np.float64).reshape(3))
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as error:
        raise ValueError(f'mission status: malformed JSON object ({error}): '
                         f'{msg.data[:200]!r}') from error
    if status.outcome not in MISSION_OUTCOMES:
        raise ValueError(f'mission status: outcome {status.outcome!r} not in {MISSION_OUTCOMES}')
    return status
