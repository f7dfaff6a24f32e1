"""
Serving the bridge's COMMAND_LONGs.

ACKs, resends, the heartbeat's confirmation, and the arming retries with a doubling pause
while PX4 answers TEMPORARILY_REJECTED.

:class:`CommandService` is a part of :class:`koopman_nav.mavlink.bridge.MavlinkBridge` (it
uses the bridge's config, logger, link and pending command).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TYPE_CHECKING

from koopman_nav.mavlink import protocol as proto
from koopman_nav.mavlink.protocol import mavlink

if TYPE_CHECKING:
    from koopman_nav.mavlink.config import BridgeConfig

_ARM_BACKOFF_FACTOR = 2.0  # the pause between TEMPORARILY_REJECTED arm requests doubles
_UINT8_MAX = 255  # COMMAND_LONG.confirmation is a uint8


@dataclass
class _Command:
    """A COMMAND_LONG in flight: its ACKs, resends and confirmation."""

    command: int
    params: tuple[float, ...]
    what: str
    attempts: int = 0
    sent_s: float | None = None
    first_sent_s: float | None = None
    result: int | None = None      # the newest ACK result not yet looked at
    accepted_s: float | None = None
    rejected: bool = False
    last_problem: str = 'no COMMAND_ACK'
    pause_s: float = 0.0           # wait before the next attempt (after a refusal)


class CommandService:
    """The pending command's service; mixed into the bridge."""

    if TYPE_CHECKING:  # the bridge's state this mixin reads and writes (set in its __init__)
        config: BridgeConfig
        _log: Any
        _conn: Any
        _target_system: int
        _target_component: int
        _pending: _Command | None
        _status_text: tuple[str, float] | None
        _unhealthy: list[str]

        def _fail(self, now_s: float, reason: str) -> None: ...  # noqa: E704 (the bridge's)

        def _send(self, build: Callable[[Any], object]) -> None: ...  # noqa: E704 (the bridge's)

    def _run_command(self, now_s: float, confirmed: bool) -> bool:
        """
        Serve the pending command; True once ``confirmed`` (by telemetry) holds.

        Sends it, reads its ACKs, resends it after a rejection or ``ack_timeout_s`` without an
        ACK, or when an accepted command is not confirmed within ``mode_confirm_timeout_s``;
        after ``1 + command_retries`` attempts the bridge fails with the reason. An arm request
        refused as TEMPORARILY_REJECTED is retried with a doubling pause until
        ``arm_timeout_s`` instead, each refusal logged with what PX4 said.
        """
        command, cfg = self._pending, self.config
        if command is None:
            return confirmed
        if confirmed:
            self._pending = None
            return True
        arming = command.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM
        if command.result is not None:
            result, command.result = command.result, None
            if result == mavlink.MAV_RESULT_ACCEPTED:
                if command.accepted_s is None:
                    command.accepted_s = now_s
            elif result != mavlink.MAV_RESULT_IN_PROGRESS:
                command.rejected = True
                command.accepted_s = None
                command.last_problem = proto.result_name(result)
                if arming and result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED:
                    command.attempts -= 1  # not a try: PX4 is not ready yet
                    command.pause_s = min(cfg.arm_retry_max_s, max(
                        cfg.ack_timeout_s, command.pause_s * _ARM_BACKOFF_FACTOR))
                    waited = now_s - (command.first_sent_s or now_s)
                    self._log.warning(
                        f'{command.what}: {command.last_problem} after {waited:.1f} s '
                        f'({self._refusal_reason(command)}); retrying in '
                        f'{command.pause_s:.1f} s, until {cfg.arm_timeout_s:.0f} s')
                    if waited >= cfg.arm_timeout_s:
                        self._fail(now_s, f'{command.what}: still {command.last_problem} '
                                          f'after {waited:.1f} s '
                                          f'({self._refusal_reason(command)})')
                        return False
                else:
                    command.pause_s = cfg.ack_timeout_s
                    self._log.warning(f'{command.what}: refused ({command.last_problem}; '
                                      f'{self._refusal_reason(command)}), attempt '
                                      f'{command.attempts} of {1 + cfg.command_retries}')
        if command.accepted_s is not None:
            if now_s - command.accepted_s < cfg.mode_confirm_timeout_s:
                return False
            command.accepted_s = None
            command.last_problem = 'accepted, but the heartbeat did not confirm it'
            self._log.warning(f'{command.what}: {command.last_problem} within '
                              f'{cfg.mode_confirm_timeout_s} s')
            due = True
        else:
            wait_s = command.pause_s if command.rejected else cfg.ack_timeout_s
            due = command.sent_s is None or now_s - command.sent_s >= wait_s
            if due and command.sent_s is not None and not command.rejected:
                command.last_problem = 'no COMMAND_ACK'
                self._log.warning(f'{command.what}: no COMMAND_ACK within '
                                  f'{cfg.ack_timeout_s} s')
        if not due or self._conn is None:
            return False
        if command.attempts >= 1 + cfg.command_retries:
            self._fail(now_s, f'{command.what} failed after {command.attempts} attempts '
                              f'({command.last_problem})')
            return False
        self._send(lambda mav: proto.command_long(
            mav, self._target_system, self._target_component, command.command, command.params,
            confirmation=min(command.attempts, _UINT8_MAX)))
        command.attempts += 1
        command.sent_s = now_s
        if command.first_sent_s is None:
            command.first_sent_s = now_s
        command.rejected = False
        return False

    def _refusal_reason(self, command: _Command) -> str:
        """Return what PX4 said since the command was first sent, and its unhealthy sensors."""
        parts = []
        if self._status_text is not None and self._status_text[1] >= (
                command.first_sent_s or 0.0):
            parts.append(f'STATUSTEXT: {self._status_text[0].strip()!r}')
        if self._unhealthy:
            parts.append(f"unhealthy: {', '.join(self._unhealthy)}")
        return '; '.join(parts) if parts else 'PX4 gave no reason'
