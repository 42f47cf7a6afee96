"""flake8 (99 columns, single quotes, as ament_flake8) over every Python file of the project.

In-process and with one job: the lint starts no process, so it runs in the fast tier.
"""

from pathlib import Path

from flake8.main.application import Application

REPO = Path(__file__).resolve().parents[1]
PATHS = ('src', 'test', 'benchmarks', 'conftest.py')


def test_flake8_is_clean(monkeypatch, capsys):
    monkeypatch.chdir(REPO)  # .flake8 is found in the working directory
    application = Application()
    application.run(['--jobs', '1', *PATHS])  # --jobs 1: no worker processes
    assert application.result_count == 0, capsys.readouterr().out
