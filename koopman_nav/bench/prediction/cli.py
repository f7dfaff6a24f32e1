"""Entry point: ``python -m koopman_nav.bench.prediction [--quick] [--out DIR] [--real DIR]``."""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
import sys
import time

from koopman_nav.bench.prediction.evaluation import evaluate_runs, limit_threads
from koopman_nav.bench.prediction.figures import plot_fig4, plot_fig5
from koopman_nav.bench.prediction.protocol import (BenchConfig, build_runs, FULL, history_samples,
                                                   QUICK)
from koopman_nav.bench.prediction.report import render_report
from koopman_nav.bench.prediction.timing import run_timing

# ----------------------------------------------------------------------------------------------
# Entry point


def run_bench(cfg: BenchConfig, out_dir: Path, mode: str,
              log: Callable[[str], None] = lambda message: None) -> str:
    """
    Run the whole benchmark, write the report and figures to ``out_dir``, return the report.

    Parameters
    ----------
    cfg : BenchConfig
        Protocol constants.
    out_dir : pathlib.Path
        Output directory (created if needed).
    mode : str
        Name of the mode, for the report header.
    log : callable, optional
        Receives progress messages.

    Returns
    -------
    str
        The report (markdown).

    """
    started = time.perf_counter()
    out_dir.mkdir(parents=True, exist_ok=True)
    runs = build_runs(cfg)
    history_len = history_samples(cfg, runs)
    results = evaluate_runs(runs, cfg, history_len, log)
    log('timing (Table II)')
    timing = run_timing(cfg, history_len)
    log('figures')
    plot_fig4(results, cfg, history_len, out_dir / 'fig4_lifting.png')
    plot_fig5(results, cfg, out_dir / 'fig5_step_and_history.png')
    report = render_report(mode, time.perf_counter() - started, cfg, runs, history_len,
                           results, timing)
    (out_dir / 'report.md').write_text(report + '\n', encoding='utf-8')
    return report


def main(argv: Sequence[str] | None = None) -> int:
    """
    Command line: ``python -m koopman_nav.bench.prediction [--quick] [--out DIR] [--real DIR]``.

    With ``--real DIR`` only the real-data benchmark runs; its report goes to OUT/real.md.
    """
    parser = argparse.ArgumentParser(description='Obstacle-position prediction benchmark')
    parser.add_argument('--quick', action='store_true',
                        help='reduced grid, fewer instants and timing repetitions (< 1 min)')
    parser.add_argument('--out', type=Path, default=Path('results/prediction'),
                        help='output directory (default: results/prediction)')
    parser.add_argument('--workers', type=int, default=None,
                        help='worker processes for the accuracy runs (default: 2)')
    parser.add_argument('--real', type=Path, default=None, metavar='DIR',
                        help='run the real-data benchmark on DIR (euroc/, uzh_fpv/, eth_ucy/)')
    parser.add_argument('--real-track-stride', type=int, default=1, metavar='N',
                        help='real data: every N-th track only (a quick subset)')
    parser.add_argument('--no-ablation', action='store_true',
                        help='real data: skip the ablation rows')
    args = parser.parse_args(argv)
    log = lambda message: print(message, file=sys.stderr, flush=True)  # noqa: E731
    limit_threads()
    if args.real is not None:
        from koopman_nav.bench.prediction.real_report import run_real
        print(run_real(args.real, args.out, track_stride=max(1, args.real_track_stride),
                       ablation=not args.no_ablation, log=log))
        return 0
    cfg = QUICK if args.quick else FULL
    if args.workers is not None:
        cfg = replace(cfg, workers=max(1, args.workers))
    report = run_bench(cfg, args.out, 'quick' if args.quick else 'full', log=log)
    print(report)
    return 0


if __name__ == '__main__':
    sys.exit(main())
