"""flake8 (99 columns, single quotes, as ament_flake8) over every Python file of the project."""

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_flake8_is_clean():
    result = subprocess.run([sys.executable, '-m', 'flake8', 'src', 'test', 'benchmarks',
                             'conftest.py'], cwd=REPO, capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
