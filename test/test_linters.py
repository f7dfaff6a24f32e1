"""
The standard linters on the whole package, with the ROS 2 Jazzy configuration.

ament_flake8 and ament_pep257 are the checks ``ament_python`` packages run in ``colcon test``
(the ros2 package templates' test_flake8.py and test_pep257.py); mypy checks the core packages
listed in setup.cfg's ``[mypy]`` section.
"""

import subprocess
import sys

from ament_flake8.main import main_with_errors as flake8_main_with_errors
from ament_pep257.main import main as pep257_main
import pytest

pytestmark = pytest.mark.linter

LINTED_PATHS = ['koopman_nav', 'test', 'launch', 'setup.py']
MYPY_TIMEOUT_S = 900


def test_flake8(repo_root, monkeypatch):
    monkeypatch.chdir(repo_root)
    rc, errors = flake8_main_with_errors(argv=LINTED_PATHS)
    assert rc == 0, f'Found {len(errors)} code style errors / warnings:\n' + '\n'.join(errors)


def test_pep257(repo_root, monkeypatch):
    monkeypatch.chdir(repo_root)
    rc = pep257_main(argv=LINTED_PATHS)
    assert rc == 0, 'Found code style errors / warnings (printed above)'


def test_mypy(repo_root):
    completed = subprocess.run([sys.executable, '-m', 'mypy', '--config-file', 'setup.cfg'],
                               cwd=repo_root, capture_output=True, text=True,
                               timeout=MYPY_TIMEOUT_S)
    assert completed.returncode == 0, completed.stdout[-6000:] + completed.stderr[-2000:]
