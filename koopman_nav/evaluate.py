"""
Headless evaluator: the whole pipeline of the paper in lockstep, without ROS.

``python -m koopman_nav.evaluate SCENARIO.yaml [--seed N] [--predictor koopman|gp|
constant_velocity|static|oracle] [--perception lidar|truth] [--params FILE] [--json FILE]
[--plots DIR]`` flies a scenario through the same cores the ROS graph runs
(:mod:`koopman_nav.evaluator.loop`), with the nodes' parameters, and prints one JSON object
(:data:`METRIC_KEYS`, defined in :mod:`koopman_nav.evaluator.metrics`). It exits 0 whatever the
outcome; a scenario or parameter file that does not validate, a scenario ``ts`` that is not the
parameters', a negative ``--seed`` or an output path that cannot be written (checked before the
mission) exits 2 with a message naming the key or option on stderr.

``--predictor oracle`` and ``--perception truth`` are the references that attribute failures
(:mod:`koopman_nav.evaluator.references`, docs/monte_carlo.md). ``--plots DIR`` writes the
paper's mission figures (Figs. 6-8) as PNGs: ``trajectory_3d.png``, ``distance.png`` and
``avoidance_top.png``.

This module is also the evaluator's facade: the names below are imported from here. Measured
choices: docs/design/evaluator.md.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import sys

from koopman_nav.evaluator.configs import (check_compatible, DEFAULT_PARAMETERS, load_configs,
                                           LoopConfigs, read_configs)
from koopman_nav.evaluator.loop import (evaluate, Evaluation, EVALUATOR_PREDICTORS, ORACLE,
                                        PERCEPTIONS, RunLog, SHARES)
from koopman_nav.evaluator.metrics import MATCH_GATE_M, METRIC_KEYS, prediction_errors
from koopman_nav.evaluator.references import oracle_predictions, truth_detections, TruthDetections
from koopman_nav.sim import load_scenario
import numpy as np

__all__ = ['check_compatible', 'check_output_dir', 'check_output_file', 'DEFAULT_PARAMETERS',
           'evaluate', 'Evaluation', 'EVALUATOR_PREDICTORS', 'EXIT_INVALID', 'load_configs',
           'LoopConfigs', 'main', 'MATCH_GATE_M', 'METRIC_KEYS', 'non_negative_seed', 'ORACLE',
           'oracle_predictions', 'PERCEPTIONS', 'prediction_errors', 'read_configs', 'RunLog',
           'SHARES', 'truth_detections', 'TruthDetections', 'write_plots']

EXIT_INVALID = 2  # exit status of a scenario or parameter file that does not validate


# --- figures (the paper's Figs. 6-8) ----------------------------------------------------------

def write_plots(evaluation: Evaluation, directory: str | Path) -> list[Path]:
    """
    Write the run's mission figures as PNGs into ``directory`` (created if needed).

    Drawn by :func:`koopman_nav.figures.mission_figures` from the run's log, with the run's own
    MPC config (the minimum-distance line follows its safety margin).

    Returns
    -------
    The paths written: ``trajectory_3d.png``, ``distance.png``, ``avoidance_top.png``.

    """
    from koopman_nav.figures import mission_figures

    log = evaluation.log
    return mission_figures(
        directory, times_s=log.times_s, positions=np.asarray(log.positions),
        truth_centres=np.asarray(log.truth_centres), truth_radii=log.truth_radii,
        clearances=np.asarray(log.clearances),
        predicted_paths=[[prediction.positions for prediction in predictions]
                         for predictions in log.predictions],
        scenario=evaluation.scenario, mpc=evaluation.configs.mpc, seed=evaluation.seed)


# --- command line -----------------------------------------------------------------------------

def non_negative_seed(text: str) -> int:
    """Parse ``--seed`` (an argparse type): an integer >= 0 (numpy seeds cannot be negative)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected a non-negative integer, got {text!r}')
    if value < 0:
        raise argparse.ArgumentTypeError(f'expected a non-negative integer, got {value}')
    return value


def check_output_file(path: str | Path, option: str) -> None:
    """
    Raise ValueError naming ``option`` unless the file ``path`` can be written.

    Its folder exists and is writable, and the file, if it exists, is a writable file; checked
    before a run, so that a typo does not cost the run.
    """
    path = Path(path)
    parent = path.parent if str(path.parent) else Path('.')
    if path.is_dir():
        raise ValueError(f'{option} {path}: is a directory')
    if not parent.is_dir():
        raise ValueError(f'{option} {path}: the folder {parent} does not exist')
    if not os.access(parent, os.W_OK | os.X_OK) or (path.exists()
                                                    and not os.access(path, os.W_OK)):
        raise ValueError(f'{option} {path}: not writable')


def check_output_dir(path: str | Path, option: str) -> None:
    """
    Raise ValueError naming ``option`` unless the folder ``path`` can be written.

    It exists and is writable, or can be created (the nearest existing ancestor is a writable
    folder); creates nothing.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f'{option} {path}: exists and is not a directory')
    existing = path
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir() or not os.access(existing, os.W_OK | os.X_OK):
        raise ValueError(f'{option} {path}: {existing} is not a writable directory')


def main(argv: list[str] | None = None) -> int:
    """
    Run the command line and return the exit status.

    0 ran; 2 invalid arguments, scenario or parameters, with a message naming the key or
    option on stderr.
    """
    parser = argparse.ArgumentParser(prog='python -m koopman_nav.evaluate',
                                     description=__doc__.strip().splitlines()[0])
    parser.add_argument('scenario', help='scenario YAML file (config/scenarios/*.yaml)')
    parser.add_argument('--seed', type=non_negative_seed, default=None,
                        help="seed of the world's random streams, >= 0 (default: the "
                        "scenario's)")
    parser.add_argument('--predictor', choices=EVALUATOR_PREDICTORS, default=None,
                        help='obstacle predictor (default: the parameter file, koopman); '
                        "'oracle': the true future of the obstacles")
    parser.add_argument('--perception', choices=PERCEPTIONS, default='lidar',
                        help="'lidar' (default) or 'truth': tracks from the ground truth")
    parser.add_argument('--params', default=str(DEFAULT_PARAMETERS),
                        help='ROS 2 parameter file of the nodes (default: %(default)s)')
    parser.add_argument('--json', metavar='FILE', help='also write the JSON object to FILE')
    parser.add_argument('--plots', metavar='DIR', help="write the paper's Figs. 6-8 as PNGs")
    args = parser.parse_args(argv)
    try:
        configs = read_configs(args.params, None if args.predictor == ORACLE
                               else args.predictor)
        scenario = load_scenario(args.scenario, lidar_defaults=configs.lidar)
        check_compatible(scenario, configs)
        if args.json:
            check_output_file(args.json, '--json')
        if args.plots:
            check_output_dir(args.plots, '--plots')
    except (OSError, ValueError) as error:
        print(f'error: {error}', file=sys.stderr)
        return EXIT_INVALID
    evaluation = evaluate(scenario, seed=args.seed, predictor=args.predictor, configs=configs,
                          perception=args.perception)
    text = json.dumps(evaluation.metrics)
    print(text)
    if args.json:
        Path(args.json).write_text(text + '\n', encoding='utf-8')
    if args.plots:
        for path in write_plots(evaluation, args.plots):
            print(f'wrote {path}', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
