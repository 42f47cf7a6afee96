"""What the lab runs on, and its one error (ROS-free)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ['LabError', 'LabOptions']


class LabError(Exception):
    """The lab cannot go on (a node failed): one line for the user."""


class LabOptions:
    """What to run the lab on.

    Parameters
    ----------
    output : path
        Report directory (``index.html``, ``results.json``, bags, models, gains).
    backend : str
        Driver backend: 'sim' (lockstep) or 'serial' (realtime, e.g. against the emulator).
    preset : str
        Simulator preset for 'sim'.
    rate_hz : float
        Sample rate [Hz].
    quick : bool
        A shorter program (fewer sweep frequencies, shorter holds) for CI.
    serial_port : str
        Device of the serial bridge (backend 'serial').
    seed : int
        Simulator noise seed.
    """

    def __init__(self, *, output: str | Path, backend: str = 'sim',
                 preset: str = 'virtual_pms', rate_hz: float = 1000.0, quick: bool = False,
                 serial_port: str = '', seed: int = 1) -> None:
        self.output = Path(output)
        self.backend = backend
        self.preset = preset
        self.rate_hz = rate_hz
        self.quick = quick
        self.serial_port = serial_port
        self.seed = seed

    @property
    def lockstep(self) -> bool:
        """Simulation runs in lockstep; hardware in real time."""
        return self.backend == 'sim'

    def driver_parameters(self, *, subscribers: int) -> dict[str, Any]:
        """Return the driver's parameters for a stage with ``subscribers`` joint_states readers."""
        params: dict[str, Any] = {'backend': self.backend, 'rate_hz': float(self.rate_hz),
                                  'command_timeout': 0.1}
        if self.lockstep:
            params.update(time_mode='lockstep', preset=self.preset, seed=self.seed,
                          lockstep_subscribers=subscribers, lockstep_timeout=2.0)
        else:
            params['time_mode'] = 'realtime'
        if self.backend == 'serial':
            params['serial.port'] = self.serial_port
        return params
