"""
The parameters of every core in the evaluator's loop, read from the nodes' parameter file.

The graph and the evaluator read the same ROS 2 parameter file (``config/koopman_nav.yaml`` by
default), so that they fly the same loop.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
import math
from pathlib import Path
from typing import Any

from koopman_nav.mpc import MpcConfig
from koopman_nav.parameters import read_node_parameters
from koopman_nav.perception import PerceptionConfig
from koopman_nav.pipeline import PipelineConfig
from koopman_nav.prediction import KoopmanConfig
from koopman_nav.sim import LidarSpec, Scenario, UavSimConfig
from koopman_nav.tracking import TrackerConfig
import yaml

DEFAULT_PARAMETERS = Path(__file__).resolve().parents[2] / 'config' / 'koopman_nav.yaml'
TS_REL_TOL = 1e-9  # [-] relative tolerance of the scenario's ts against the parameters'


@dataclass(frozen=True)
class LoopConfigs:
    """
    The parameters of every core in the loop, as the nodes read them.

    Attributes
    ----------
    perception, tracking, prediction, mpc, pipeline: the cores' configs.
    uav: the simulated UAV; lidar: the LiDAR defaults a scenario's ``lidar:`` overrides.

    """

    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    tracking: TrackerConfig = field(default_factory=TrackerConfig)
    prediction: KoopmanConfig = field(default_factory=KoopmanConfig)
    mpc: MpcConfig = field(default_factory=MpcConfig)
    pipeline: PipelineConfig = field(default_factory=PipelineConfig)
    uav: UavSimConfig = field(default_factory=UavSimConfig)
    lidar: LidarSpec = field(default_factory=LidarSpec)


def load_configs(path: str | Path = DEFAULT_PARAMETERS, predictor: str | None = None
                 ) -> LoopConfigs:
    """
    Read every core's parameters from a ROS 2 parameter file (the nodes' own sections).

    Args
    ----
    path: the parameter file (``config/koopman_nav.yaml`` layout).
    predictor: overrides ``pipeline.predictor`` of the koopman_mpc section when given.

    Raises
    ------
    ValueError: a missing section or an invalid parameter.

    """
    mpc_node = read_node_parameters(path, 'koopman_mpc')
    simulator = read_node_parameters(path, 'simulator')
    pipeline = PipelineConfig.from_parameters(mpc_node)
    if predictor is not None:
        pipeline = replace(pipeline, predictor=predictor)
    return LoopConfigs(
        perception=PerceptionConfig.from_parameters(
            read_node_parameters(path, 'perception_module')),
        tracking=TrackerConfig.from_parameters(read_node_parameters(path, 'obstacle_tracker')),
        prediction=KoopmanConfig.from_parameters(mpc_node, 'prediction'),
        mpc=MpcConfig.from_parameters(mpc_node, 'mpc'),
        pipeline=pipeline,
        uav=UavSimConfig(**_group(simulator, 'uav', UavSimConfig)),
        lidar=LidarSpec(**_group(simulator, 'lidar', LidarSpec)))


def _group(parameters: Mapping[str, Any], prefix: str, cls: type) -> dict[str, Any]:
    """Return the ``prefix.`` parameters as keyword arguments of the dataclass ``cls``."""
    head = f'{prefix}.'
    known = {f.name for f in fields(cls)}
    options = {name[len(head):]: value for name, value in parameters.items()
               if name.startswith(head)}
    unknown = sorted(set(options) - known)
    if unknown:
        raise ValueError(f'unknown {prefix} option(s) {unknown}; expected some of '
                         f'{sorted(known)}')
    return {key: tuple(value) if isinstance(value, list) else value
            for key, value in options.items()}


def check_compatible(scenario: Scenario, configs: LoopConfigs) -> None:
    """
    Check that the scenario can be flown with these parameters.

    Raises ValueError naming the key for a scenario ``ts`` that is not the planner's
    (``mpc.ts``) or the tracker's (``tracking.ts``).
    """
    for name, value in (('mpc.ts', configs.mpc.ts), ('tracking.ts', configs.tracking.ts)):
        if not math.isclose(scenario.ts, value, rel_tol=TS_REL_TOL):
            raise ValueError(f"ts: the scenario's control period {scenario.ts:g} s is not the "
                             f'{name} of the parameters ({value:g} s)')


def read_configs(path: str | Path, predictor: str | None = None) -> LoopConfigs:
    """
    Read the parameters as :func:`load_configs` does, with every error named.

    Every way a parameter file can be bad (unreadable, not YAML, a wrong value) raises
    ValueError or OSError naming the file and the key.
    """
    try:
        return load_configs(path, predictor)
    except yaml.YAMLError as error:
        raise ValueError(f'--params {path}: not valid YAML ({error})') from None
    except TypeError as error:
        raise ValueError(f'--params {path}: {error}') from None
