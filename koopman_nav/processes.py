"""
The launcher's processes: one node a process, never orphaned.

Each node's output is forwarded with a prefix; nodes stop in order (SIGINT, SIGTERM,
SIGKILL). No ROS here.
"""

from __future__ import annotations

from dataclasses import dataclass
import os
from pathlib import Path
import signal
import subprocess
import threading
from typing import TextIO

PACKAGE_ROOT = Path(__file__).resolve().parents[1]
STOP_GRACE_S = 5.0  # [s] a node gets this long after SIGINT (then SIGTERM, as long again)


@dataclass(frozen=True)
class NodeCommand:
    """One node process: its ``name`` and the ``argv`` that starts it."""

    name: str
    argv: list[str]


class NodeProcess:
    """A node's process whose output lines are forwarded with a ``[name]`` prefix."""

    def __init__(self, command: NodeCommand, env: dict[str, str], out: TextIO,
                 lock: threading.Lock) -> None:
        self.name = command.name
        self._interrupted = False
        # Its own session: Ctrl-C reaches the launcher only, which stops the nodes in order.
        self.process = subprocess.Popen(command.argv, env=env, stdout=subprocess.PIPE,
                                        stderr=subprocess.STDOUT, text=True, bufsize=1,
                                        start_new_session=True,
                                        preexec_fn=_interrupt_when_parent_dies)
        self._thread = threading.Thread(target=self._forward, args=(out, lock), daemon=True)
        self._thread.start()

    def _forward(self, out: TextIO, lock: threading.Lock) -> None:
        for line in self.process.stdout:
            with lock:
                out.write(f'[{self.name}] {line.rstrip()}\n')
                out.flush()

    def returncode(self) -> int | None:
        """None while running, else the exit status."""
        return self.process.poll()

    def interrupt(self) -> None:
        """SIGINT: the node's clean shutdown begins (``stop`` then sends no second one)."""
        self._interrupted = self._signal(signal.SIGINT)

    def _signal(self, sig: int) -> bool:
        if self.process.poll() is not None:
            return False
        try:
            os.killpg(self.process.pid, sig)
        except ProcessLookupError:
            return False
        return True

    def stop(self, grace_s: float = STOP_GRACE_S) -> int:
        """
        Stop the node and return its exit status.

        SIGINT (a node's clean shutdown), then SIGTERM, then SIGKILL, each given ``grace_s``.
        """
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if sig == signal.SIGINT and self._interrupted:
                pass  # already sent by interrupt(): give it its grace
            elif not self._signal(sig):
                break
            try:
                self.process.wait(timeout=grace_s)
                break
            except subprocess.TimeoutExpired:
                continue
        self.process.wait()
        self._thread.join(timeout=STOP_GRACE_S)
        return self.process.returncode


_PR_SET_PDEATHSIG = 1  # prctl option (linux/prctl.h)


def _interrupt_when_parent_dies() -> None:
    """
    Ask, in the child before exec, for a SIGINT when the launcher dies.

    Even when it dies by SIGKILL, so no node is orphaned (and px4_bridge still hands the
    vehicle over). Linux only; elsewhere a no-op.
    """
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGINT, 0, 0, 0)
    except (OSError, AttributeError):
        pass


def child_environment() -> dict[str, str]:
    """Return the nodes' environment: this one, DDS on loopback, this checkout importable."""
    env = dict(os.environ)
    # Mandatory here, and harmless elsewhere: discovery stays on this host.
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env['PYTHONUNBUFFERED'] = '1'
    paths = [str(PACKAGE_ROOT)] + [p for p in env.get('PYTHONPATH', '').split(os.pathsep) if p]
    env['PYTHONPATH'] = os.pathsep.join(dict.fromkeys(paths))
    return env
