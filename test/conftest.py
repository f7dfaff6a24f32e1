"""
Shared pytest fixtures and session set-up for the koopman_nav test suite.

Importing this module keeps DDS on loopback for every test process: any test that starts rclpy
inherits ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a ROS_DOMAIN_ID of its own, unless the
caller (normally scripts/env.sh) already chose them.
"""

import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
# Fast DDS derives its UDP ports from the domain id; 10..99 is safe with the default layout.
os.environ.setdefault('ROS_DOMAIN_ID', str(os.getpid() % 90 + 10))

REPO_ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def rng():
    """Return a freshly seeded NumPy generator, so every test draws the same numbers."""
    return np.random.default_rng(12345)


@pytest.fixture(scope='session')
def repo_root():
    """Return the root of the koopman_nav checkout (the directory holding package.xml)."""
    return REPO_ROOT


@pytest.fixture
def context():
    """A ROS 2 context of the test's own, shut down afterwards (imports rclpy only here)."""
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx)
    yield ctx
    ctx.try_shutdown()
