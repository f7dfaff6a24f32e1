"""
Shared pytest fixtures, session set-up and the test tiers of the koopman_nav suite.

Importing this module keeps DDS on loopback for every test process: any test that starts rclpy
inherits ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a ROS_DOMAIN_ID of its own, unless the
caller (normally scripts/env.sh) already chose them.

Every test belongs to one tier (docs/testing.md), selectable with ``scripts/test -m <tier>``:
a test without a tier marker is ``unit``. The tiers are enforced here: a ``unit`` or
``property`` test that starts a process fails, and only ``graph`` and ``process`` tests may
start rclpy.
"""

import os
from pathlib import Path
import subprocess

import numpy as np
import pytest

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
# Fast DDS derives its UDP ports from the domain id; 10..99 is safe with the default layout.
os.environ.setdefault('ROS_DOMAIN_ID', str(os.getpid() % 90 + 10))
# pytest-xdist workers share the caller's environment: each worker moves
# to a domain of its own, so the workers' graphs never see each other.
if os.environ.get('PYTEST_XDIST_WORKER', '').startswith('gw'):
    _shift = 1 + int(os.environ['PYTEST_XDIST_WORKER'][2:])
    os.environ['ROS_DOMAIN_ID'] = str((int(os.environ['ROS_DOMAIN_ID']) - 10 + _shift) % 90 + 10)

REPO_ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def rng():
    """Return a freshly seeded NumPy generator, so every test draws the same numbers."""
    return np.random.default_rng(12345)


@pytest.fixture(scope='session')
def repo_root():
    """Return the root of the koopman_nav checkout (the directory holding package.xml)."""
    return REPO_ROOT


TIERS = ('unit', 'property', 'integration', 'graph', 'process', 'linter')
# Tiers whose tests run in the test process alone: no rclpy, no child process.
IN_PROCESS_TIERS = ('unit', 'property')


def tier_of(item: pytest.Item) -> str:
    """Return the tier marker of a collected test ('unit' when it has none)."""
    marked = [name for name in TIERS if item.get_closest_marker(name) is not None]
    if len(marked) > 1:
        raise pytest.UsageError(f'{item.nodeid} has more than one tier marker: {marked}')
    if marked:
        return marked[0]
    # A hypothesis test is a property test without saying so.
    hypothesis_test = getattr(getattr(item, 'obj', None), 'is_hypothesis_test', False)
    return 'property' if hypothesis_test else 'unit'


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Give every test its tier marker (``unit`` when it has none), so ``-m <tier>`` selects it."""
    for item in items:
        tier = tier_of(item)
        if item.get_closest_marker(tier) is None:
            item.add_marker(getattr(pytest.mark, tier))


@pytest.fixture(autouse=True)
def _tier_guard(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> None:
    """Fail a ``unit`` or ``property`` test that starts a child process: it belongs elsewhere."""
    tier = tier_of(request.node)
    if tier not in IN_PROCESS_TIERS:
        return

    def refuse(popen, args, *rest, **kwargs):
        raise AssertionError(f'a {tier} test started a process ({args!r:.80}): mark it '
                             '@pytest.mark.process (see docs/testing.md)')

    monkeypatch.setattr(subprocess.Popen, '_execute_child', refuse)


@pytest.fixture
def context(request: pytest.FixtureRequest):
    """Return a ROS 2 context of the test's own, shut down afterwards (rclpy is imported here)."""
    if tier_of(request.node) in IN_PROCESS_TIERS:
        raise AssertionError('only graph and process tests start rclpy: mark the test '
                             '@pytest.mark.graph (see docs/testing.md)')
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx)
    yield ctx
    ctx.try_shutdown()
