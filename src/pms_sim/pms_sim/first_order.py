"""The first-order velocity model G(s) = k / (tau s + 1) and its YAML model file.

The model file is what identification writes and controller design reads (SPEC §3
"Models"). It is a plain YAML mapping::

    model:
      k: 168.29                 # DC gain [rad/s per V]
      k_rpm_per_volt: 1607.0    # the same gain in the lab's unit [rpm per V]
      tau: 0.01017              # time constant [s]
      delay: 0.0                # dead time [s]
      method: step              # how it was obtained (step, frequency, dominant_pole, ...)
      tau_definition: ...       # which definition of tau the method follows
      experiment: ...           # the experiment (bag, segment) it came from
      fit: {...}                # fit quality: standard errors, NRMSE fit [%], ...
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import yaml

from pms_sim.errors import ModelFileError, ParameterError

__all__ = ['RPM_PER_RAD_PER_S', 'FirstOrderModel', 'load_model', 'save_model']

#: rad/s -> rpm, the handout's kw = 60 / (2 pi).
RPM_PER_RAD_PER_S = 60.0 / (2.0 * math.pi)


@dataclasses.dataclass(frozen=True)
class FirstOrderModel:
    """First-order velocity model from DAC voltage to shaft speed.

    Parameters
    ----------
    k : float
        DC gain [rad/s per V].
    tau : float
        Time constant [s].
    delay : float
        Dead time [s].
    method : str
        How the model was obtained.
    tau_definition : str
        Which definition of tau the method follows (a second-order plant has no single one).
    experiment : str
        The experiment the model came from.
    fit : dict
        Fit quality figures (standard errors, NRMSE fit, window), free form.
    """

    k: float
    tau: float
    delay: float = 0.0
    method: str = 'unknown'
    tau_definition: str = ''
    experiment: str = ''
    fit: dict[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ('k', 'tau', 'delay'):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ParameterError(f'model {name} must be a finite number, got {value!r}')
        if self.k == 0.0:
            raise ParameterError('model k must be non-zero [rad/s per V]')
        if self.tau <= 0.0:
            raise ParameterError(f'model tau must be positive [s], got {self.tau!r}')
        if self.delay < 0.0:
            raise ParameterError(f'model delay must be >= 0 [s], got {self.delay!r}')

    @property
    def k_rpm_per_volt(self) -> float:
        """DC gain in the lab's unit [rpm per V]."""
        return self.k * RPM_PER_RAD_PER_S

    def transfer_function(self, *, units: str = 'si'):
        """Return G(s) = k / (tau s + 1) as a python-control TransferFunction.

        Parameters
        ----------
        units : {'si', 'lab'}
            'si' gives rad/s per V, 'lab' gives rpm per V. The delay is not included
            (use ``control.pade`` where it matters).
        """
        import control

        if units not in ('si', 'lab'):
            raise ParameterError(f"units must be 'si' or 'lab', got {units!r}")
        gain = self.k if units == 'si' else self.k_rpm_per_volt
        return control.tf([gain], [self.tau, 1.0])

    def to_dict(self) -> dict[str, Any]:
        """Return the model-file mapping (the value under the ``model`` key)."""
        return {
            'k': float(self.k),
            'k_rpm_per_volt': float(self.k_rpm_per_volt),
            'tau': float(self.tau),
            'delay': float(self.delay),
            'method': self.method,
            'tau_definition': self.tau_definition,
            'experiment': self.experiment,
            'fit': _plain(self.fit),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> 'FirstOrderModel':
        """Build a model from a model-file mapping; 'k' and 'tau' are required."""
        missing = [key for key in ('k', 'tau') if key not in data]
        if missing:
            raise ModelFileError(f'model lacks {", ".join(missing)}')
        return cls(
            k=float(data['k']), tau=float(data['tau']), delay=float(data.get('delay', 0.0)),
            method=str(data.get('method', 'unknown')),
            tau_definition=str(data.get('tau_definition', '')),
            experiment=str(data.get('experiment', '')), fit=dict(data.get('fit') or {}))


def _plain(value: Any) -> Any:
    """Convert numpy scalars and tuples to plain YAML-safe Python values."""
    if isinstance(value, dict):
        return {str(key): _plain(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(item) for item in value]
    if hasattr(value, 'item') and callable(value.item):
        return value.item()
    return value


def save_model(model: FirstOrderModel, path: str | Path) -> Path:
    """Write ``model`` as a model YAML file and return its path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = ('# First-order PMS velocity model G(s) = k / (tau s + 1): '
            'k [rad/s per V], k_rpm_per_volt [rpm per V], tau [s], delay [s]\n')
    text += yaml.safe_dump({'model': model.to_dict()}, sort_keys=False)
    path.write_text(text)
    return path


def load_model(path: str | Path) -> FirstOrderModel:
    """Read a model YAML file written by :func:`save_model` (or by hand).

    Raises
    ------
    ModelFileError
        The file is missing, is not YAML, or lacks ``model.k`` / ``model.tau``.
    """
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as error:
        raise ModelFileError(f'cannot read model file {path}: {error.strerror}') from None
    except yaml.YAMLError as error:
        raise ModelFileError(f'model file {path} is not valid YAML: {error}') from None
    if not isinstance(data, dict) or not isinstance(data.get('model'), dict):
        raise ModelFileError(f'model file {path} has no "model" mapping')
    try:
        return FirstOrderModel.from_dict(data['model'])
    except (ModelFileError, ParameterError, TypeError, ValueError) as error:
        raise ModelFileError(f'model file {path}: {error}') from None
