"""
Margins that know their uncertainty (issue 12, item 7).

The planner keeps each step's calibrated prediction error on top of R + R_i + delta, and the
pipeline passes the Koopman predictor's radius per step when
``pipeline.uncertainty_margin`` > 0.
"""

from koopman_nav.mpc import MpcConfig, MpcPlanner, ObstaclePrediction
from koopman_nav.perception import Detections
from koopman_nav.pipeline import ControlStep, PipelineConfig
from koopman_nav.tracking import Tracker, TrackerConfig
import numpy as np
import pytest

H = 15


def _still_obstacle(extra=None):
    positions = np.tile([3.0, 0.0, 2.0], (H + 1, 1))
    return ObstaclePrediction(positions, 0.5, uncertainty_m=extra)


def test_the_planner_keeps_each_steps_uncertainty_on_top_of_the_distance():
    planner = MpcPlanner(MpcConfig(horizon_steps=H))
    state = np.array([0.0, 0.0, 2.0, 0.0, 0.0, 0.0])
    plain = planner.qp_data(state, [10.0, 0.0, 2.0], [_still_obstacle()])[0]
    widths = np.linspace(0.0, 0.6, H + 1)
    wider = planner.qp_data(state, [10.0, 0.0, 2.0], [_still_obstacle(widths)])[0]
    assert np.allclose(wider.offsets_m[0] - plain.offsets_m[0], widths)
    with pytest.raises(ValueError, match='uncertainty_m'):
        _still_obstacle(np.full(H + 1, -0.1))
    with pytest.raises(ValueError, match='uncertainty_m'):
        _still_obstacle(np.zeros(H))


def test_the_pipeline_passes_the_calibrated_radius_when_asked():
    tracker = Tracker(TrackerConfig())
    outputs = {}
    for margin in (0.0, 0.5):
        control = ControlStep(MpcConfig(horizon_steps=H),
                              pipeline=PipelineConfig(uncertainty_margin=margin))
        tracker = Tracker(TrackerConfig())
        tracks = []
        for k in range(40):  # a mover on a circle, 8 s of history
            t = 0.2 * k
            centre = np.array([[5.0 + 2.0 * np.cos(0.5 * t), 2.0 * np.sin(0.5 * t), 2.0]])
            tracks = tracker.update(t, Detections(centre, np.array([0.5])))
            output = control.step(t, [0.0, 0.0, 2.0], np.zeros(3), [10.0, 0.0, 2.0], tracks)
        outputs[margin] = output
    assert outputs[0.0].predictions and outputs[0.0].predictions[0].uncertainty_m is None
    widths = outputs[0.5].predictions[0].uncertainty_m
    assert widths.shape == (H + 1,) and widths[0] == 0.0
    assert np.all(np.isfinite(widths)) and np.all(widths >= 0.0) and widths[-1] > widths[1]
    # The calibrated radius itself is carried whatever the margin (RViz draws it).
    for margin, output in outputs.items():
        radius = output.predictions[0].prediction_radius_m
        assert radius.shape == (H + 1,) and radius[0] == 0.0 and np.all(radius[1:] > 0.0)
        if margin > 0.0:
            assert output.predictions[0].uncertainty_m == pytest.approx(margin * radius)
    with pytest.raises(ValueError, match='uncertainty_margin'):
        PipelineConfig(uncertainty_margin=-1.0)
