import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def run_cli(*args: str, timeout: float = 300.0) -> subprocess.CompletedProcess:
    """Run the installed `skyfleet` entry point (as a user would) and capture its output."""
    env = dict(os.environ, RERUN_ANALYTICS="0")
    return subprocess.run(
        [sys.executable, "-m", "skyfleet", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
        cwd=ROOT,
    )


@pytest.fixture
def cli():
    return run_cli
