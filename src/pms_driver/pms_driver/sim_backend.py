"""The ``sim`` backend: the virtual PMS of pms_sim, stepped one sample period per sample."""

from __future__ import annotations

from pms_sim.parameters import SimulatorParameters
from pms_sim.simulator import MotorSimulator, Sample

__all__ = ['SimBackend']


class SimBackend:
    """Simulated motor behind the :class:`pms_driver.backend.Backend` Protocol.

    Parameters
    ----------
    params : SimulatorParameters
        Plant and effects (a preset plus overrides).
    seed : int
        Noise seed.
    """

    name = 'sim'
    supports_lockstep = True

    def __init__(self, params: SimulatorParameters, *, seed: int = 0) -> None:
        self._params = params
        self._seed = seed
        self._sim: MotorSimulator | None = None
        self._held = 0.0

    @property
    def device(self) -> str:
        """The simulated rig, named by its noise seed ('sim seed N')."""
        return f'sim seed {self._seed}'

    @property
    def simulator(self) -> MotorSimulator:
        """The simulator, once :meth:`open` made it."""
        assert self._sim is not None, 'open() first'
        return self._sim

    def open(self, *, sample_time: float) -> Sample:
        self._sim = MotorSimulator(self._params, sample_time=sample_time, seed=self._seed)
        self._held = 0.0
        return self._sim.last_sample

    def reconfigure(self, params: SimulatorParameters | None = None, *,
                    sample_time: float | None = None) -> None:
        """Change the plant or the sample time while running (state kept)."""
        self.simulator.reconfigure(params, sample_time=sample_time)
        if params is not None:
            self._params = params

    def apply(self, voltage: float) -> None:
        self._held = voltage

    def sample(self) -> Sample:
        return self.simulator.step(self._held)

    def reset(self) -> Sample:
        self._held = 0.0
        return self.simulator.reset()

    def state(self) -> str:
        return 'ok (simulated)'

    def counters(self) -> dict[str, int]:
        """Return no counters: the simulator has no device to count faults of."""
        return {}

    def close(self) -> None:
        self._held = 0.0
