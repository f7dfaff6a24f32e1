"""The parameter file and the code's defaults must not drift apart."""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

from koopman_nav.mpc import MpcConfig
from koopman_nav.parameters import flatten, group, read_node_parameters
from koopman_nav.prediction import KoopmanConfig
import pytest

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'koopman_nav.yaml'


def test_prediction_parameters_are_the_config_fields():
    parameters = group(read_node_parameters(CONFIG, 'koopman_mpc'), 'prediction')
    assert set(parameters) == {f.name for f in fields(KoopmanConfig)}


def test_prediction_parameters_equal_the_code_defaults():
    parameters = read_node_parameters(CONFIG, 'koopman_mpc')
    assert KoopmanConfig.from_parameters(parameters) == KoopmanConfig()


def test_mpc_parameters_are_the_config_fields():
    parameters = group(read_node_parameters(CONFIG, 'koopman_mpc'), 'mpc')
    assert set(parameters) == {f.name for f in fields(MpcConfig)}


def test_mpc_parameters_equal_the_code_defaults():
    parameters = read_node_parameters(CONFIG, 'koopman_mpc')
    assert MpcConfig.from_parameters(parameters) == MpcConfig()


def test_flatten_names_nested_groups_with_dots():
    assert flatten({'a': {'b': 1, 'c': {'d': [1, 2]}}, 'e': 'x'}) == {
        'a.b': 1, 'a.c.d': [1, 2], 'e': 'x'}


def test_missing_node_section_is_a_clear_error(tmp_path):
    path = tmp_path / 'params.yaml'
    path.write_text('other_node:\n  ros__parameters:\n    x: 1\n')
    with pytest.raises(ValueError, match='no "koopman_mpc: ros__parameters:" section'):
        read_node_parameters(path, 'koopman_mpc')
