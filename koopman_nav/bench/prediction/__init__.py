"""
Obstacle-position prediction benchmark: the paper's Tables I/II and Figs. 4/5, and the targets.

Run ``python -m koopman_nav.bench.prediction [--quick] [--out DIR]``.  It writes ``report.md``,
``fig4_lifting.png`` and ``fig5_step_and_history.png`` to DIR (default ``results/prediction``)
and prints the report. With ``--real DIR`` it runs the real-data benchmark instead
(:mod:`koopman_nav.bench.prediction.real`) and writes ``real.md``.

Modules: :mod:`.protocol` (constants, trajectories, runs), :mod:`.evaluation`, :mod:`.timing`,
:mod:`.report`, :mod:`.figures`, :mod:`.cli`; real data in :mod:`.real` and :mod:`.real_report`.

The benchmark reproduces the prediction evaluation of Bueno et al. ("Koopman-Based Dynamic
Environment Prediction for Safe UAV Navigation", Section V, Tables I and II, Figs. 4 and 5) on
synthetic trajectories and extends it with the protocol of the project's calibration study
(``prediction-calibration.md``, sections 1, 2, 5 and 6).  It only uses the public contract of
:mod:`koopman_nav.prediction`: :func:`forecast`, :class:`KoopmanConfig` and
:class:`KoopmanPredictor`.

Protocol, in short: each trajectory is sampled every Ts with iid Gaussian noise per axis (seeded
per run); at prediction instants 1 s apart, once the history buffer is full, every method gets
the same last samples and predicts N steps; the error of step mu is the Euclidean distance to
the noise-free position; per instant the RMSE, MAE and maximum over mu = 1..N are taken, and the
tables report their means over instants (and how many instants have a maximum above 5 m).
Everything that produces numbers is a separate function: trajectory catalogue
(:func:`trajectory_families`), evaluation (:func:`evaluate`), aggregation (:func:`summarize`),
timing (:func:`time_methods`), report (:func:`render_report`) and plots (:func:`plot_fig4`,
:func:`plot_fig5`).
"""

from __future__ import annotations

from koopman_nav.bench.prediction.cli import main, run_bench  # noqa: F401
from koopman_nav.bench.prediction.evaluation import (_StreamingPredictor,  # noqa: F401
                                                     _THREAD_LIMITS, evaluate, evaluate_run,
                                                     evaluate_runs, group, instant_metrics,
                                                     InstantErrors, limit_threads,
                                                     mean_error_per_step, RunResult, summarize,
                                                     Summary)
from koopman_nav.bench.prediction.figures import (_step_axis, path_snapshot,  # noqa: F401
                                                  plot_fig4, plot_fig5)
from koopman_nav.bench.prediction.protocol import (_spread, BenchConfig, build_runs,  # noqa: F401
                                                   CV, FULL, GP, GP_FAIR, gp_window_s,
                                                   history_label, history_methods, history_samples,
                                                   KOOPMAN_DEFAULT, KOOPMAN_PAPER,
                                                   koopman_window_s, lifting_label,
                                                   lifting_methods, MAIN_LABELS, main_methods,
                                                   method_window_s, MethodSpec, NO_SELECTION,
                                                   PAPER_FAMILIES, PAPER_TABLE_I,
                                                   PAPER_TABLE_II_MS, PERIODS, prediction_instants,
                                                   PRESET_STYLES, QUICK, Run, sample_run,
                                                   STREAMING, STREAMING_METHOD,
                                                   trajectory_families)
from koopman_nav.bench.prediction.report import (_beats, _cell, _family_label,  # noqa: F401
                                                 _ratio, _shared_parameters, _table, _triple,
                                                 evaluate_targets, render_failures,
                                                 render_figure_tables, render_protocol,
                                                 render_report, render_setup, render_table_i,
                                                 render_table_ii, render_targets, TargetRow)
from koopman_nav.bench.prediction.timing import (_call_durations_ns, _fmt,  # noqa: F401
                                                 run_timing, time_methods, Timing, timing_calls,
                                                 TimingReport)
