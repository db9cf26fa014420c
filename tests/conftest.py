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


def run_cli_here(*args: str) -> subprocess.CompletedProcess:
    """`skyfleet …` in this process (`skyfleet.cli.main`, its stdout, stderr and exit status
    captured as `run_cli` gives them): the same command without a fresh interpreter's imports
    (torch, numba, the package: ≈ 2-4 s of CPU a call). For tests of what a command does; the
    entry point itself is `run_cli`'s (tests/test_cli_run.py)."""
    import contextlib
    import io

    from skyfleet.cli import main

    out, err = io.StringIO(), io.StringIO()
    cwd = os.getcwd()
    old = os.environ.get("RERUN_ANALYTICS")
    os.environ["RERUN_ANALYTICS"] = "0"
    try:
        os.chdir(ROOT)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main(list(args))
            except SystemExit as exc:  # argparse's usage errors
                code = exc.code if isinstance(exc.code, int) else 2
    finally:
        os.chdir(cwd)
        if old is None:
            os.environ.pop("RERUN_ANALYTICS", None)
        else:
            os.environ["RERUN_ANALYTICS"] = old
    return subprocess.CompletedProcess(["skyfleet", *args], code, out.getvalue(), err.getvalue())


@pytest.fixture
def cli_here():
    return run_cli_here
