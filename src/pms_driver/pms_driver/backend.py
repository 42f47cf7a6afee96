"""The driver's hardware abstraction: one Protocol, implemented by sim, serial and comedi.

Timing contract (sample and hold at the tick)::

    tick k:  sample_k = backend.sample()   # measure at t_k; voltage = what was held since t_k-1
             ... publish sample_k, choose the command v_k ...
             backend.apply(v_k)            # hold v_k from now until tick k+1

In ``lockstep`` the driver calls ``apply`` with the answer to sample k before sample k+1
is taken; in ``realtime`` it also calls ``apply`` as soon as a command arrives during
(t_k, t_k+1), so the loop carries no extra sample of delay.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from pms_sim.simulator import Sample

__all__ = ['Sample', 'Backend']


@runtime_checkable
class Backend(Protocol):
    """A motor the driver can run: the simulator or a real rig."""

    #: backend name, as in the driver's ``backend`` parameter
    name: str
    #: True when the backend can be stepped faster than real time (``lockstep`` mode)
    supports_lockstep: bool

    @property
    def device(self) -> str:
        """The device this backend drives (/diagnostics ``hardware_id``), e.g. 'sim seed 0'."""

    def open(self, *, sample_time: float) -> Sample:
        """Connect, drive 0 V, and return the first sample; ``sample_time`` in s."""

    def apply(self, voltage: float) -> None:
        """Hold ``voltage`` [V] (already clamped and checked finite) until the next sample."""

    def sample(self) -> Sample:
        """Return the measurement at this instant (simulated backends advance one period).

        Raises
        ------
        pms_driver.errors.BackendError
            The device failed; the driver drives 0 V, reports it and retries.
        """

    def reset(self) -> Sample:
        """Bring the rig to its initial state (sim: rest at angle 0; rig: zero the encoder)."""

    def reconfigure(self, *, sample_time: float) -> None:
        """Follow a new sample period ``sample_time`` [s] while running (state kept)."""

    def counters(self) -> dict[str, int]:
        """Return the device's fault and traffic counters for /diagnostics ({} if none)."""

    def state(self) -> str:
        """One-line state for /diagnostics (e.g. 'ok', 'reconnecting: no reply')."""

    def close(self) -> None:
        """Drive 0 V and release the device."""
