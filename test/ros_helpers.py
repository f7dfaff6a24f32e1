"""Helpers of the in-process ROS 2 node tests (the ``context`` fixture is in conftest.py)."""

import time

DEADLINE_S = 30.0  # [s] generous bound on every wait; the loops exit as soon as they can


def spin_until(executor, condition, what):
    """Spin ``executor`` until ``condition()`` holds; fail naming ``what`` after DEADLINE_S."""
    deadline = time.monotonic() + DEADLINE_S
    while not condition():
        assert time.monotonic() < deadline, f'timed out waiting for {what}'
        executor.spin_once(timeout_sec=0.05)
