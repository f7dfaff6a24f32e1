"""
Every matplotlib figure of the package, drawn from explicit arrays and the configs used.

:mod:`.mission`: the mission figures (the paper's Figs. 6-8) of an evaluator run or of a
recorded flight; :mod:`.benchmarks`: the Monte Carlo, MPC and prediction benchmarks' figures.
The callers (the evaluator, the launcher, the benchmarks) compute the data; these functions only
draw it. Matplotlib is imported inside the functions, with the Agg backend, so that importing
this package costs nothing and needs no display.
"""

from __future__ import annotations

from koopman_nav.figures.benchmarks import (clearance_histogram, Curve, history_figure,
                                            lifting_figure, mpc_scaling_figure,
                                            success_rate_figure)
from koopman_nav.figures.mission import (mission_figures, plot_avoidance_top, plot_distance,
                                         plot_trajectory_3d, recorded_mission_figures)

__all__ = ['clearance_histogram', 'Curve', 'history_figure', 'lifting_figure',
           'mission_figures', 'mpc_scaling_figure', 'plot_avoidance_top', 'plot_distance',
           'plot_trajectory_3d', 'recorded_mission_figures', 'success_rate_figure']
