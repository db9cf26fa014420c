"""`skyfleet node` as a user meets it before any flight: a mistake in its command line is one
line and exit 2, and a stop asked for while it is still waiting for its vehicle ends it at
once (nothing to wind down yet) instead of when the wait times out. The flights themselves:
tests/test_swarm_nodes.py (slow)."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time

import pytest

N = 4
SET = ["--set", f"n_uav={N}"]


@pytest.fixture(scope="module")
def kits(tmp_path_factory):
    d = tmp_path_factory.mktemp("kits") / "kits"
    r = subprocess.run(
        [sys.executable, "-m", "skyfleet", "keys", "issue", "--out", str(d), *SET, "--seed", "1"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    return d


def _silent_port() -> int:
    """A UDP port on 127.0.0.1 that nobody answers from (bound here, never read)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    _silent_port.keep.append(s)  # type: ignore[attr-defined]
    return port


_silent_port.keep = []  # type: ignore[attr-defined]


def _node(kits, *args: str, node: int = 0, cwd=None) -> list[str]:
    base = [sys.executable, "-m", "skyfleet", "node", "--id", str(node), "--keys",
            str(kits / f"node-{node:02d}"), "--start", repr(time.time() + 60.0),
            "--mesh", "127.0.0.1:9", *SET, "--seed", "1"]  # fmt: skip
    return base + list(args)


@pytest.mark.parametrize(
    "args,node,fragment",
    [
        (["--vehicle", "udpout:127.0.0.1:9"], 4, "--id = 4: the scenario has 4 aircraft (0..3)"),
        (["--vehicle", "nowhere"], 0, "--vehicle: "),
        (["--vehicle", "udpout:127.0.0.1:9", "--scheme", "gto"], 0, "--scheme = 'gto': not in a"),
        (["--vehicle", "udpout:127.0.0.1:9", "--ledger", "/no/such/dir/l.db"], 0,
         "its directory does not exist"),
    ],
)  # fmt: skip
def test_bad_input_is_one_line(kits, tmp_path, args, node, fragment) -> None:
    keys = node if node < N else 0
    cmd = _node(kits, *args, node=node)
    cmd[cmd.index("--keys") + 1] = str(kits / f"node-{keys:02d}")
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert fragment in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_an_existing_ledger_of_another_chain_is_refused_untouched(kits, tmp_path) -> None:
    led = tmp_path / "node-00.db"
    led.write_bytes(b"not a ledger")
    r = subprocess.run(
        _node(kits, "--vehicle", "udpout:127.0.0.1:9", "--ledger", str(led)),
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert str(led) in r.stderr
    assert led.read_bytes() == b"not a ledger"


@pytest.mark.parametrize(
    "sig", [signal.SIGTERM, pytest.param(signal.SIGINT, marks=pytest.mark.slow)]
)  # one handler takes both signals
def test_a_stop_while_waiting_for_the_vehicle_ends_the_node_at_once(kits, tmp_path, sig) -> None:
    """Its vehicle never answers: the node would wait 30 s for a HEARTBEAT. One signal ends
    it within seconds, with exit 130 and one line."""
    port = _silent_port()
    p = subprocess.Popen(
        _node(kits, "--vehicle", f"udpout:127.0.0.1:{port}"),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
    )  # fmt: skip
    try:
        assert p.stderr is not None
        seen: list[str] = []
        while not any("taking its vehicle over" in line for line in seen):  # it waits now
            line = p.stderr.readline()
            assert line, "".join(seen)
            seen.append(line)
        time.sleep(1.0)
        assert p.poll() is None, p.communicate()[1]
        t0 = time.monotonic()
        p.send_signal(sig)
        _, rest = p.communicate(timeout=20)
        err = "".join(seen) + rest
        took = time.monotonic() - t0
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, err
    assert took < 5.0, took
    assert err.strip().splitlines()[-1] == "skyfleet node: interrupted"
