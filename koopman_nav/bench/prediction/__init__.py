"""Obstacle-position prediction benchmark: the paper's Tables I/II and Figs. 4/5, and the targets.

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

from koopman_nav.bench.prediction.protocol import (  # noqa: F401
    BenchConfig, FULL, QUICK, PAPER_TABLE_I, PAPER_TABLE_II_MS, PAPER_FAMILIES, KOOPMAN_DEFAULT,
    KOOPMAN_PAPER, GP, CV, STREAMING, MAIN_LABELS, PERIODS, GP_FAIR, STREAMING_METHOD,
    NO_SELECTION, PRESET_STYLES, _spread, trajectory_families, MethodSpec, koopman_window_s,
    gp_window_s, main_methods, lifting_label, history_label, lifting_methods, history_methods,
    Run, build_runs, method_window_s, history_samples, prediction_instants, sample_run)
from koopman_nav.bench.prediction.evaluation import (  # noqa: F401
    InstantErrors, evaluate, _StreamingPredictor, instant_metrics, Summary, summarize,
    mean_error_per_step, RunResult, evaluate_run, _THREAD_LIMITS, limit_threads, evaluate_runs,
    group)
from koopman_nav.bench.prediction.timing import (  # noqa: F401
    _fmt, Timing, timing_calls, time_methods, _call_durations_ns, TimingReport, run_timing)
from koopman_nav.bench.prediction.report import (  # noqa: F401
    _ratio, _triple, _cell, _table, _family_label, render_protocol, _shared_parameters,
    render_table_i, TargetRow, _beats, evaluate_targets, render_targets, render_table_ii,
    render_figure_tables, render_failures, render_setup, render_report)
from koopman_nav.bench.prediction.figures import (  # noqa: F401
    path_snapshot, _step_axis, plot_fig4, plot_fig5)
from koopman_nav.bench.prediction.cli import (  # noqa: F401
    run_bench, main)
