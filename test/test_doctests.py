"""The Examples sections of the packages' docstrings, run as doctests (as python-control's).

Every module of the four packages whose source holds a ``>>>`` example is imported (the
installed copy, as every test) and run with ``doctest.testmod``; an example that cannot run
here says ``# doctest: +SKIP``.
"""

import doctest
import importlib
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / 'src'


def modules_with_examples():
    """Return the dotted names of the package modules whose source has a ``>>>`` line."""
    names = []
    for package in sorted(path for path in SRC.iterdir() if (path / path.name).is_dir()):
        for path in sorted((package / package.name).rglob('*.py')):
            if '>>>' in path.read_text():
                parts = path.relative_to(package).with_suffix('').parts
                names.append('.'.join(parts[:-1] if parts[-1] == '__init__' else parts))
    return names


MODULES = modules_with_examples()


def test_the_examples_are_found():
    assert {'pms_sim.simulator', 'pms_controllers.pid', 'pms_driver.calibration'} <= set(MODULES)


@pytest.mark.parametrize('name', MODULES)
def test_the_examples_run(name):
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS)
    assert result.failed == 0, f'{result.failed} of {result.attempted} examples failed (above)'
