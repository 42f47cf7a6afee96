"""Exceptions of pms_driver."""

__all__ = ['DriverError', 'BackendError', 'SampleMissed', 'BackendUnavailable']


class DriverError(Exception):
    """Base class of every pms_driver error."""


class BackendError(DriverError):
    """The device failed (lost, timed out, bad data); the driver drives 0 V and reconnects."""


class SampleMissed(BackendError):
    """One sample did not arrive in time, but the device is connected and holds its output.

    The driver skips the sample and keeps the command (the watchdog still runs).
    """


class BackendUnavailable(DriverError):
    """A backend cannot be used on this machine (missing library or device): say why."""
