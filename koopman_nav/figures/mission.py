"""
The mission figures: the paper's Figs. 6-8 of one flight, from the evaluator or a recording.

``trajectory_3d.png`` (Fig. 6: the UAV from start to goal with the obstacles' paths),
``distance.png`` (Fig. 7: centre distance from the UAV to the nearest obstacle, with the minimum
distance d = R + R_i + delta the MPC imposes and the contact distance R + R_i) and
``avoidance_top.png`` (Fig. 8: top view of the closest avoidance, with the obstacle's predicted
paths at a few instants before it). The MPC line uses the flight's own :class:`MpcConfig`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from koopman_nav.evaluator.metrics import MATCH_GATE_M
from koopman_nav.mpc import MpcConfig
from koopman_nav.sim import Scenario
import numpy as np
from numpy.typing import NDArray

# Instants of the top-view avoidance figure (Fig. 8): this many predictions, this far apart [s],
# ending at the closest approach.
AVOIDANCE_INSTANTS = 4
AVOIDANCE_SPACING_S = 1.0
FIGURE_DPI = 120
MPC_LINE_LABEL = 'd = R + R_i + delta (MPC)'


def pyplot() -> Any:
    """Return matplotlib.pyplot on the Agg backend (imported on first use)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def save(figure: Any, path: Path) -> Path:
    """Save ``figure`` to ``path`` at :data:`FIGURE_DPI`, close it and return the path."""
    plt = pyplot()
    figure.tight_layout()
    figure.savefig(path, dpi=FIGURE_DPI)
    plt.close(figure)
    return path


def mission_figures(directory: str | Path, *, times_s: Sequence[float],
                    positions: NDArray[np.float64], truth_centres: NDArray[np.float64],
                    truth_radii: NDArray[np.float64], clearances: NDArray[np.float64],
                    predicted_paths: Sequence[Sequence[NDArray[np.float64]]],
                    scenario: Scenario, mpc: MpcConfig, seed: int) -> list[Path]:
    """
    Write the three mission figures as PNGs into ``directory`` (created if needed).

    Args
    ----
    times_s: (K,) [s] the control periods' times; positions: (K + 1, 3) UAV positions [m];
    truth_centres: (K + 1, M, 3) obstacle centres [m]; truth_radii: (M,) [m];
    clearances: (K + 1, M) surface distances minus the UAV radius [m];
    predicted_paths: per period k < K, the predicted paths planned against, each (H + 1, 3) [m];
    scenario: the scenario flown; mpc: the planner's config of the flight (its uav_radius_m and
    safety_margin_m draw the d line); seed: the world's seed, for the title.

    Returns
    -------
    The paths written: trajectory_3d.png, distance.png, avoidance_top.png.

    """
    plt = pyplot()
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    positions = np.asarray(positions)
    truth = np.asarray(truth_centres)
    colours = plt.rcParams['axes.prop_cycle'].by_key()['color']
    written = []

    figure = plt.figure(figsize=(8, 6))
    plot_trajectory_3d(figure.add_subplot(projection='3d'), positions, truth, scenario, seed,
                       colours)
    written.append(save(figure, directory / 'trajectory_3d.png'))

    figure, axes = plt.subplots(figsize=(8, 4))
    plot_distance(axes, np.arange(positions.shape[0]) * scenario.ts, positions, truth,
                  truth_radii, clearances, mpc, scenario.uav.radius)
    written.append(save(figure, directory / 'distance.png'))

    figure, axes = plt.subplots(figsize=(8, 6))
    plot_avoidance_top(axes, times_s, positions, truth, truth_radii, clearances,
                       predicted_paths, scenario.ts, colours)
    written.append(save(figure, directory / 'avoidance_top.png'))
    return written


def recorded_mission_figures(directory: str | Path, *, times_s: Sequence[float],
                             positions: NDArray[np.float64], obstacles: NDArray[np.float64],
                             predicted_paths: Sequence[Sequence[NDArray[np.float64]]],
                             scenario: Scenario, mpc: MpcConfig, seed: int | None = None
                             ) -> list[Path]:
    """
    Write the mission figures of a recorded flight (the launcher's ``--record``).

    Args
    ----
    times_s: (K,) [s] the recorded periods' times; positions: (K + 1, 3) UAV positions [m];
    obstacles: (K + 1, M, 4) the true obstacles per row, x y z radius [m];
    predicted_paths: per period k < K, the predicted paths, each (H + 1, 3) [m];
    scenario: the scenario flown; mpc: the planner's config of the flight (``configs.mpc`` of
    the parameter file it flew with); seed: for the title (default: the scenario's, or 0).

    Returns
    -------
    The paths written, as :func:`mission_figures`.

    """
    positions = np.asarray(positions, dtype=np.float64)
    obstacles = np.asarray(obstacles, dtype=np.float64)
    centres = obstacles[:, :, :3]
    clearances = (np.linalg.norm(centres - positions[:, None, :], axis=2) - obstacles[:, :, 3]
                  - scenario.uav.radius)
    return mission_figures(directory, times_s=times_s, positions=positions,
                           truth_centres=centres, truth_radii=obstacles[0, :, 3],
                           clearances=clearances, predicted_paths=predicted_paths,
                           scenario=scenario, mpc=mpc,
                           seed=(scenario.seed or 0) if seed is None else seed)


def plot_trajectory_3d(axes: Any, positions: NDArray[np.float64], truth: NDArray[np.float64],
                       scenario: Scenario, seed: int, colours: Sequence[str]) -> None:
    """Draw Fig. 6 on 3D ``axes``: the UAV path, start, goal and every obstacle's path."""
    axes.plot(*positions.T, color='k', linewidth=2, label='UAV')
    axes.scatter(*scenario.uav.start, color='g', marker='o', label='start')
    axes.scatter(*scenario.uav.goal, color='r', marker='*', s=80, label='goal')
    for index in range(truth.shape[1]):
        axes.plot(*truth[:, index].T, color=colours[index % len(colours)], linestyle='--',
                  label=f'obstacle {index + 1}')
    axes.set_xlabel('x [m]')
    axes.set_ylabel('y [m]')
    axes.set_zlabel('z [m]')
    axes.set_title(f'{scenario.name}: trajectory (seed {seed})')
    axes.legend(loc='upper left', fontsize='small')


def plot_distance(axes: Any, times_s: NDArray[np.float64], positions: NDArray[np.float64],
                  truth: NDArray[np.float64], truth_radii: NDArray[np.float64],
                  clearances: NDArray[np.float64], mpc: MpcConfig, uav_radius_m: float) -> None:
    """
    Draw Fig. 7 on ``axes``: the centre distance to the nearest obstacle over ``times_s``.

    With the minimum distance the MPC imposes, ``mpc.uav_radius_m + R_i +
    mpc.safety_margin_m`` (labelled :data:`MPC_LINE_LABEL`), and the contact distance
    ``uav_radius_m + R_i`` (the scenario's UAV radius).
    """
    if truth.shape[1]:
        distances = np.linalg.norm(truth - positions[:, None, :], axis=2)  # (K + 1, M)
        nearest = np.argmin(np.asarray(clearances), axis=1)
        rows = np.arange(nearest.size)
        radii = np.asarray(truth_radii)[nearest]
        axes.plot(times_s, distances[rows, nearest], color='k', label='distance to nearest')
        axes.plot(times_s, mpc.uav_radius_m + radii + mpc.safety_margin_m, color='r',
                  linestyle='--', label=MPC_LINE_LABEL)
        axes.plot(times_s, uav_radius_m + radii, color='r', linestyle=':',
                  label='contact R + R_i')
    axes.set_xlabel('t [s]')
    axes.set_ylabel('centre distance [m]')
    axes.set_title('Distance from the UAV to the nearest obstacle')
    axes.legend(fontsize='small')
    axes.grid(True, alpha=0.3)


def plot_avoidance_top(axes: Any, times_s: Sequence[float], positions: NDArray[np.float64],
                       truth: NDArray[np.float64], truth_radii: NDArray[np.float64],
                       clearances: NDArray[np.float64],
                       predicted_paths: Sequence[Sequence[NDArray[np.float64]]], ts: float,
                       colours: Sequence[str]) -> None:
    """
    Draw Fig. 8 on ``axes``: the top view of the closest avoidance, with predicted paths.

    The paths of the obstacle approached closest, predicted at :data:`AVOIDANCE_INSTANTS`
    instants :data:`AVOIDANCE_SPACING_S` apart ending at the closest approach (the predictions
    within :data:`MATCH_GATE_M` of its true centre), with the obstacle at each instant.
    """
    from matplotlib.patches import Circle

    axes.plot(positions[:, 0], positions[:, 1], color='k', linewidth=2, label='UAV')
    if truth.shape[1] and len(predicted_paths):
        clearance = np.asarray(clearances)[:len(predicted_paths)]
        closest_k, obstacle = np.unravel_index(int(np.argmin(clearance)), clearance.shape)
        axes.plot(truth[:, obstacle, 0], truth[:, obstacle, 1], color='b', linestyle='--',
                  label=f'obstacle {obstacle + 1} (truth)')
        spacing = max(1, int(round(AVOIDANCE_SPACING_S / ts)))
        instants = list(range(closest_k, -1, -spacing))[:AVOIDANCE_INSTANTS][::-1]
        for number, k in enumerate(instants):
            colour = colours[(number + 1) % len(colours)]
            for path in predicted_paths[k]:
                gap = np.linalg.norm(truth[k, obstacle] - path[0])
                if gap <= MATCH_GATE_M:
                    axes.plot(path[:, 0], path[:, 1], color=colour, marker='.',
                              label=f'predicted at t = {times_s[k]:.1f} s')
            axes.plot(positions[k, 0], positions[k, 1], 'o', color=colour)
            axes.add_patch(Circle(tuple(truth[k, obstacle, :2]),
                                  float(truth_radii[obstacle]), color=colour, fill=False))
        window = positions[instants[0]:closest_k + 1 + spacing * AVOIDANCE_INSTANTS]
        centre = truth[closest_k, obstacle, :2]
        span = max(4.0, float(np.abs(window[:, :2] - centre).max()) + 1.0)
        axes.set_xlim(centre[0] - span, centre[0] + span)
        axes.set_ylim(centre[1] - span, centre[1] + span)
    axes.set_aspect('equal')
    axes.set_xlabel('x [m]')
    axes.set_ylabel('y [m]')
    axes.set_title('Top view of the closest avoidance, with predicted paths')
    axes.legend(fontsize='small')
    axes.grid(True, alpha=0.3)
