"""
Obstacle-position prediction benchmark: the paper's Tables I/II and Figs. 4/5, and the targets.

Run ``python -m koopman_nav.bench.prediction [--quick] [--out DIR]``. It writes ``report.md``,
``fig4_lifting.png`` and ``fig5_step_and_history.png`` to DIR (default ``results/prediction``)
and prints the report. With ``--real DIR`` it runs the real-data benchmark instead
(:mod:`.real`, :mod:`.real_report`) and writes ``real.md``.

The benchmark reproduces the prediction evaluation of Bueno et al. (Section V, Tables I and II,
Figs. 4 and 5) on synthetic trajectories, extended with the protocol of the project's
calibration study, through the public contract of :mod:`koopman_nav.prediction` only. Each
trajectory is sampled every Ts with iid Gaussian noise; at instants 1 s apart every method gets
the same history and predicts N steps, scored against the noise-free positions.

Modules: :mod:`.protocol` (constants, trajectories, methods, runs), :mod:`.evaluation` (errors
and summaries), :mod:`.timing` (Table II), :mod:`.report` (Markdown), :mod:`.figures` (the data
of Figs. 4 and 5, drawn by :mod:`koopman_nav.figures`), :mod:`.cli`. This package exports the
protocol as a library (what the ablation and the tests use); everything else is imported from
its submodule.
"""

from __future__ import annotations

from koopman_nav.bench.prediction.cli import main, run_bench
from koopman_nav.bench.prediction.evaluation import (evaluate, evaluate_runs, InstantErrors,
                                                     summarize, Summary)
from koopman_nav.bench.prediction.protocol import (BenchConfig, build_runs, FULL, MethodSpec,
                                                   prediction_instants, QUICK, Run)

__all__ = ['BenchConfig', 'build_runs', 'evaluate', 'evaluate_runs', 'FULL', 'InstantErrors',
           'main', 'MethodSpec', 'prediction_instants', 'QUICK', 'Run', 'run_bench', 'summarize',
           'Summary']
