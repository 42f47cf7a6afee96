"""Lint of every Python file of the project, in-process (no process is started: fast tier).

flake8 as ament_flake8 (99 columns, single quotes; ``.flake8``) and pydocstyle as
ament_pep257: the pep257 convention without D100-D107 (missing docstrings), D203, D212 and
D404 (ament_pep257's default ignore list).
"""

from pathlib import Path

import pydocstyle
from flake8.main.application import Application
from pydocstyle.config import ConfigurationParser

REPO = Path(__file__).resolve().parents[1]
PATHS = ('src', 'test', 'benchmarks', 'conftest.py')
#: ament_pep257's default ``--ignore`` list, added to the pep257 convention's own.
AMENT_PEP257_IGNORE = frozenset({'D100', 'D101', 'D102', 'D103', 'D104', 'D105', 'D106',
                                 'D107', 'D203', 'D212', 'D404'})
EXCLUDED_DIRS = frozenset({'.venv', 'build'})
#: as pydocstyle's command line: a property's summary names what it is ('The gains in use.')
PROPERTY_DECORATORS = frozenset(ConfigurationParser.DEFAULT_PROPERTY_DECORATORS.split(','))


def python_files():
    """Return every project .py file of ``PATHS`` (not the venv or the build tree)."""
    files = []
    for name in PATHS:
        path = REPO / name
        candidates = [path] if path.is_file() else sorted(path.rglob('*.py'))
        files += [file for file in candidates
                  if not EXCLUDED_DIRS & set(file.relative_to(REPO).parts)]
    return files


def test_flake8_is_clean(monkeypatch, capsys):
    monkeypatch.chdir(REPO)  # .flake8 is found in the working directory
    application = Application()
    application.run(['--jobs', '1', *PATHS])  # --jobs 1: no worker processes
    assert application.result_count == 0, capsys.readouterr().out


def test_docstrings_follow_the_ament_pep257_convention():
    select = pydocstyle.conventions['pep257'] - AMENT_PEP257_IGNORE
    files = python_files()
    assert len(files) > 100  # the walk found the project
    errors = [f'{error.filename}:{error.line} {error.code} {error.short_desc}'
              if isinstance(error, pydocstyle.Error) else str(error)
              for error in pydocstyle.check([str(file) for file in files], select=select,
                                            property_decorators=PROPERTY_DECORATORS)]
    assert not errors, '\n'.join(errors)
