"""What the lab runs on, and its one error (ROS-free)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from pms_ident.segment_marks import SEGMENTS_TOPIC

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
    namespace : str
        The rig's namespace (``/rig2``; empty: none): every node of the lab runs in it.

    Raises
    ------
    LabError
        ``namespace`` is not a ROS namespace.
    """

    def __init__(self, *, output: str | Path, backend: str = 'sim',
                 preset: str = 'virtual_pms', rate_hz: float = 1000.0, quick: bool = False,
                 serial_port: str = '', seed: int = 1, namespace: str = '') -> None:
        self.output = Path(output)
        self.backend = backend
        self.preset = preset
        self.rate_hz = rate_hz
        self.quick = quick
        self.serial_port = serial_port
        self.seed = seed
        self.namespace = '/' + namespace.strip('/') if namespace.strip('/') else ''
        if not re.fullmatch(r'(/[A-Za-z][A-Za-z0-9_]*)*', self.namespace):
            raise LabError(f'namespace {namespace!r}: give a ROS namespace such as /rig2 '
                           '(letters, digits and _, each part starting with a letter)')

    def qualified(self, name: str) -> str:
        """Return the fully qualified name of the relative topic or service ``name``."""
        return f'{self.namespace}/{name}'

    def recorded_topics(self) -> dict[str, str]:
        """Return the topics of the rig's bags, as ``identify_cli.read_recording`` takes them."""
        return {'joint_states_topic': self.qualified('joint_states'),
                'segments_topic': self.qualified(SEGMENTS_TOPIC)}

    def remappings(self) -> dict[str, str]:
        """Return the remapping that puts a node in the rig's namespace ({} for none)."""
        return {'__ns': self.namespace} if self.namespace else {}

    @property
    def lockstep(self) -> bool:
        """Simulation runs in lockstep; hardware in real time."""
        return self.backend == 'sim'

    def loop_parameters(self) -> dict[str, Any]:
        """Return the parameters of the nodes that answer samples (controller, experiment).

        In lockstep no deadline is at stake, and SCHED_FIFO nodes would starve the driver
        and the recorder, which run at normal priority (two FIFO answerers on 2 cores
        halved the lockstep rate): the lab runs them at normal priority there.
        """
        return {'realtime_priority': 0} if self.lockstep else {}

    def driver_parameters(self, *, subscribers: int) -> dict[str, Any]:
        """Return the driver's parameters for a stage with ``subscribers`` joint_states readers."""
        params: dict[str, Any] = {'backend': self.backend, 'rate_hz': float(self.rate_hz),
                                  'command_timeout': 0.1}
        if self.lockstep:
            # the lockstep_timeout is long enough never to fire while the lab runs: once an
            # experiment has left, the driver waits for its stop instead of stepping on
            # without commands as the moment of the stop allows (a bag's length would vary)
            params.update(time_mode='lockstep', preset=self.preset, seed=self.seed,
                          lockstep_subscribers=subscribers, lockstep_timeout=30.0)
        else:
            params['time_mode'] = 'realtime'
        if self.backend == 'serial':
            params['serial.port'] = self.serial_port
        return params
