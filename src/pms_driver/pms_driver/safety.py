"""Command safety, ROS-free: refuse non-finite commands, clamp, watchdog, enable.

Times are in seconds on the driver's clock (sample time in lockstep, monotonic wall time in
realtime), so the watchdog means the same thing in both modes.
"""

from __future__ import annotations

import dataclasses
import math

__all__ = ['SafetyLimits', 'CommandGate']


@dataclasses.dataclass(frozen=True)
class SafetyLimits:
    """Limits applied to every command.

    Parameters
    ----------
    max_voltage : float
        Commands are clamped to +- this [V].
    command_timeout : float
        No command for longer than this drives 0 V [s].
    """

    max_voltage: float = 2.5
    command_timeout: float = 0.1

    def validate(self) -> 'SafetyLimits':
        """Return self, or raise ValueError naming the bad field."""
        if not (math.isfinite(self.max_voltage) and 0.0 <= self.max_voltage):
            raise ValueError(f'max_voltage must be finite and >= 0 V, got {self.max_voltage}')
        if not (math.isfinite(self.command_timeout) and self.command_timeout > 0.0):
            raise ValueError(f'command_timeout must be positive [s], got {self.command_timeout}')
        return self


class CommandGate:
    """Holds the latest valid command and decides the voltage to apply at each tick.

    Counters (for /diagnostics): ``rejected`` non-finite commands, ``saturated`` ticks whose
    command was clamped, ``watchdog_trips`` (transitions into the timed-out state).
    """

    def __init__(self, limits: SafetyLimits, *, now: float) -> None:
        self.limits = limits.validate()
        self.enabled = True
        self._command = 0.0
        self._received_at = now
        self._have_command = False
        self._timed_out = False
        self.rejected = 0
        self.saturated = 0
        self.watchdog_trips = 0
        self.commands = 0

    def offer(self, voltage: float, *, now: float) -> bool:
        """Take a new command [V] received at ``now`` [s]; refuse (False) a non-finite one."""
        if not math.isfinite(voltage):
            self.rejected += 1
            return False
        self._command = voltage
        self._received_at = now
        self._have_command = True
        self.commands += 1
        return True

    @property
    def timed_out(self) -> bool:
        """True while the watchdog holds the output at 0 V."""
        return self._timed_out

    def select(self, *, now: float) -> float:
        """Return the voltage to hold from ``now`` [s] on.

        0 V when disabled or timed out, otherwise the latest command clamped to
        +-max_voltage.
        """
        stale = not self._have_command or now - self._received_at > self.limits.command_timeout
        if stale and self._have_command and not self._timed_out:
            self.watchdog_trips += 1
        self._timed_out = stale and self._have_command
        if not self.enabled or stale:
            return 0.0
        limit = self.limits.max_voltage
        if abs(self._command) > limit:
            self.saturated += 1
            return math.copysign(limit, self._command)
        return self._command

    def forget(self) -> None:
        """Drop the held command (after enable, reset or a device fault): 0 V until a new one."""
        self._have_command = False
        self._timed_out = False
