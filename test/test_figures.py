"""The figures module: the margin line follows the configs given, and matplotlib stays lazy."""

from __future__ import annotations

from pathlib import Path
import subprocess
import sys

from koopman_nav import figures
from koopman_nav.figures import mission
from koopman_nav.mpc import MpcConfig
from koopman_nav.sim import load_scenario
import numpy as np
import pytest

RADIUS_M = 0.5  # [m] the obstacle's radius in the synthetic record


def _margin_line(axes):
    return next(line for line in axes.get_lines() if line.get_label() == mission.MPC_LINE_LABEL)


def _scenario():
    return load_scenario(Path(__file__).resolve().parents[1] / 'config' / 'scenarios'
                         / 'head_on.yaml')


def _record(steps=6):
    """Return a straight flight past one still obstacle: times, positions, obstacles, paths."""
    positions = np.column_stack([np.linspace(0.0, 3.0, steps + 1), np.zeros(steps + 1),
                                 np.full(steps + 1, 1.5)])
    obstacles = np.tile([2.0, 1.5, 1.5, RADIUS_M], (steps + 1, 1, 1))
    paths = [[np.tile([2.0, 1.5, 1.5], (4, 1))] for _ in range(steps)]
    return 0.2 * np.arange(steps), positions, obstacles, paths


@pytest.fixture
def drawn(monkeypatch):
    """Return {file name: its Axes}, filled as the figures module saves each figure."""
    axes_by_file = {}
    save = mission.save

    def keep(figure, path):
        axes_by_file[path.name] = list(figure.axes)
        return save(figure, path)

    monkeypatch.setattr(mission, 'save', keep)
    return axes_by_file


@pytest.mark.parametrize('margin_m', [0.3, 0.7])
def test_the_distance_figure_draws_the_margin_of_the_configs_given(margin_m):
    from matplotlib.figure import Figure

    times, positions, obstacles, _ = _record()
    centres = obstacles[:, :, :3]
    clearances = np.linalg.norm(centres - positions[:, None], axis=2) - RADIUS_M - 0.3
    mpc = MpcConfig(safety_margin_m=margin_m)
    axes = Figure().subplots()
    figures.plot_distance(axes, np.arange(positions.shape[0]) * 0.2, positions, centres,
                          obstacles[0, :, 3], clearances, mpc, 0.3)
    line = _margin_line(axes)
    np.testing.assert_allclose(line.get_ydata(), mpc.uav_radius_m + RADIUS_M + margin_m)


def test_a_recorded_mission_draws_the_margin_of_its_configs(tmp_path, drawn):
    times, positions, obstacles, paths = _record()
    mpc = MpcConfig(safety_margin_m=0.7)
    written = figures.recorded_mission_figures(
        tmp_path, times_s=times, positions=positions, obstacles=obstacles,
        predicted_paths=paths, scenario=_scenario(), mpc=mpc)
    assert [path.name for path in written] == ['trajectory_3d.png', 'distance.png',
                                               'avoidance_top.png']
    assert all(path.stat().st_size > 0 for path in written)
    line = _margin_line(drawn['distance.png'][0])
    np.testing.assert_allclose(line.get_ydata(), mpc.uav_radius_m + RADIUS_M + 0.7)


@pytest.mark.process
def test_importing_the_plotting_callers_does_not_import_matplotlib():
    probe = ('import sys\n'
             'import koopman_nav.figures, koopman_nav.evaluate, koopman_nav.bench.mpc\n'
             'import koopman_nav.bench.monte_carlo, koopman_nav.bench.prediction\n'
             "print('matplotlib' in sys.modules)")
    result = subprocess.run([sys.executable, '-c', probe], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == 'False'


def test_the_figures_use_the_agg_backend(tmp_path):
    import matplotlib

    times, positions, obstacles, paths = _record()
    figures.recorded_mission_figures(tmp_path, times_s=times, positions=positions,
                                     obstacles=obstacles, predicted_paths=paths,
                                     scenario=_scenario(), mpc=MpcConfig())
    assert matplotlib.get_backend().lower() == 'agg'


def test_the_launchers_record_figures_draw_the_margin_it_flew_with(tmp_path, drawn):
    """Check that ``record_figures`` of a record flown with a 0.7 m margin draws 0.7 m, not 0.3."""
    from koopman_nav.launch import record_figures

    times, positions, obstacles, paths = _record()
    rows = [{'time_s': float(t), 'position': list(p), 'obstacles': o.tolist(),
             'predictions': [path.tolist() for path in paths[0]]}
            for t, p, o in zip(list(times) + [times[-1] + 0.2], positions, obstacles)]
    mpc = MpcConfig(safety_margin_m=0.7)
    record_figures(rows, _scenario(), tmp_path, mpc=mpc)
    line = _margin_line(drawn['distance.png'][0])
    np.testing.assert_allclose(line.get_ydata(), mpc.uav_radius_m + RADIUS_M + 0.7)
