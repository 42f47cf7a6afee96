"""Exceptions of pms_controllers."""

__all__ = ['PmsControllersError', 'GainsError', 'InputError', 'DesignError']


class PmsControllersError(Exception):
    """Base class of every pms_controllers error."""


class GainsError(PmsControllersError, ValueError):
    """A gain or limit is invalid; ``field`` names it and the message says what is allowed.

    Parameters
    ----------
    field : str
        The offending field of :class:`pms_controllers.pid.PidGains` (also the ROS
        parameter name).
    message : str
        What is wrong and what would be accepted.
    """

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f'{field}: {message}')
        self.field = field


class InputError(PmsControllersError, ValueError):
    """A controller input (setpoint, measurement, dt) was refused; the state is unchanged."""


class DesignError(PmsControllersError):
    """A controller design cannot be computed from the given model or specification."""
