"""Recordings read back with Rerun's own reader: the layout sent with every recording and the
entities each of its views shows, a run streamed live over gRPC on loopback and received by
Rerun's own client (`rerun --save URL`), episodes one after another, and the options' errors."""

import json
import os
import signal
import socket
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
RERUN = Path(sys.executable).with_name("rerun")


def _read(path: Path) -> tuple[int, dict[str, dict], dict[str, list]]:
    """(blueprint stores, views by id: class, origin, contents, name; the recording's chunks
    by entity path, as record batches)."""
    from rerun.chunk import RrdReader

    with warnings.catch_warnings():  # a streamed file has no footer: read it whole
        warnings.simplefilter("ignore")
        reader = RrdReader(path)
    blueprints, recordings = reader.blueprints(), reader.recordings()
    assert len(recordings) == 1
    views: dict[str, dict] = {}
    for chunk in reader.stream(store=blueprints[0]).to_chunks():
        batch = chunk.to_record_batch()
        view = views.setdefault(chunk.entity_path.removesuffix("/ViewContents"), {})
        for name in batch.schema.names:
            if name.startswith(("ViewBlueprint:", "ViewContents:")):
                view[name.split(":")[1]] = batch.column(name).to_pylist()[-1]
    entities: dict[str, list] = {}
    for chunk in reader.stream(store=recordings[0]).to_chunks():
        entities.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    views = {k: v for k, v in views.items() if "class_identifier" in v}
    return len(blueprints), views, entities


def _shown(view: dict, entities) -> set[str]:
    """The recorded entities a view shows: its contents queries (``$origin/**`` and the like)
    resolved against the recording's entity paths."""
    origin = "/" + view["space_origin"][0].strip("/")
    out: set[str] = set()
    for rule in view["query"]:
        sign, expr = ("-", rule[1:].strip()) if rule.startswith("-") else ("+", rule.lstrip("+ "))
        expr = expr.replace("$origin", origin)
        if expr.endswith("/**"):
            base = expr[:-3]
            hit = {e for e in entities if e == base or e.startswith(base + "/")}
        else:
            hit = {expr} & set(entities)
        out = out | hit if sign == "+" else out - hit
    return out


def _values(entities, path: str, column: str) -> tuple[np.ndarray, np.ndarray]:
    """(sim_time in s, values) of one scalar or style component of an entity, in time order."""
    times, values = [], []
    for batch in entities[path]:
        if column not in batch.schema.names:
            continue
        vals = batch.column(column).to_pylist()
        ts = batch.column("sim_time").to_pylist() if "sim_time" in batch.schema.names else None
        for k, v in enumerate(vals):
            if v is not None:
                t = ts[k] if ts else None
                times.append(np.nan if t is None else t.total_seconds())
                values.append(v[0])
    order = np.argsort(times, kind="stable")
    return np.asarray(times)[order], np.asarray(values)[order]


def _check_layout(n_blueprints, views, entities, n_uav: int, chain: bool) -> dict[str, set]:
    assert n_blueprints == 1
    by_name = {v["display_name"][0]: v for v in views.values()}
    shown = {name: _shown(v, entities) for name, v in by_name.items()}
    for name, got in shown.items():
        assert got, f"view {name!r} ({by_name[name]['space_origin']}) shows nothing"
    fleet = shown["Fleet"]
    assert by_name["Fleet"]["class_identifier"] == ["3D"]
    for e in ("/world/offloads", "/world/links", "/world/devices", "/world/uav/0/trail"):
        assert e in fleet, e
    assert {f"/world/uav/{i}" for i in range(n_uav)} <= fleet
    rep = shown["Reputation (red: malicious)"]
    assert rep == {f"/timeline/reputation/uav_{i}" for i in range(n_uav)}
    assert shown["Task completion rate"] == {"/timeline/metrics/tcr"}
    assert shown["Mean delay, s"] == {"/timeline/metrics/delay_s"}
    assert shown["Energy per task, J"] == {"/timeline/metrics/energy_task_j"}
    assert ("Chain events" in by_name) == chain
    if chain:
        assert by_name["Chain events"]["class_identifier"] == ["TextLog"]
        assert shown["Chain events"] == {"/events/chain"}
        assert "/timeline/chain/blocks" in shown["Blocks, view changes"]
    return shown


def test_a_recording_opens_in_its_layout_and_each_view_has_its_entities(cli, tmp_path):
    rrd = tmp_path / "run.rrd"
    r = cli(
        "run", "--scheme", "greedy", "--chain", "--set", 'trust.engine="pbft"', "--slots", "30",
        "--json", "--record", str(rrd),
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    n_bp, views, entities = _read(rrd)
    shown = _check_layout(n_bp, views, entities, 20, chain=True)
    assert "/world/shards/0" in shown["Fleet"] and "/world/primaries" in shown["Fleet"]
    # the metrics so far end on the run's own summary
    for key in ("tcr", "delay_s", "energy_task_j"):
        t, v = _values(entities, f"/timeline/metrics/{key}", "Scalars:scalars")
        assert len(v) == 30 and t[-1] == pytest.approx(30 * out["slot_s"])
        assert v[-1] == pytest.approx(out[key], rel=1e-6), key
    assert 0.0 <= _values(entities, "/timeline/metrics/tcr", "Scalars:scalars")[1].min() <= 1.0
    # each reputation series ends on the node's reputation; the malicious ones drawn red
    _, blocks = _values(entities, "/timeline/chain/blocks", "Scalars:scalars")
    assert blocks[-1] == out["blocks"]
    for node in out["nodes"]:
        path = f"/timeline/reputation/uav_{node['id']}"
        assert _values(entities, path, "Scalars:scalars")[1][-1] == pytest.approx(
            node["reputation"], abs=1e-6
        )
        (color,) = _values(entities, path, "SeriesLines:colors")[1]
        red = (color >> 24) & 0xFF > 200 and (color >> 8) & 0xFF < 80
        assert red == node["malicious"], (node, hex(color))


def test_eval_records_its_episodes_one_after_another(cli, tmp_path):
    rrd = tmp_path / "eval.rrd"
    r = cli(
        "eval", "--scheme", "local", "--episodes", "2", "--slots", "10", "--no-chain",
        "--record", str(rrd), "--json",
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    n_bp, views, entities = _read(rrd)
    _check_layout(n_bp, views, entities, 20, chain=False)
    t, tcr = _values(entities, "/timeline/metrics/tcr", "Scalars:scalars")
    dt = out["slot_s"]
    assert np.allclose(t, dt * np.r_[1:11, 11:21])  # the second episode after the first
    per = [e["tcr"] for e in out["per_episode"]]
    assert tcr[9] == pytest.approx(per[0]) and tcr[19] == pytest.approx(per[1])


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for(path: Path, text: str, proc: subprocess.Popen, timeout_s: float) -> str:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        got = path.read_text()
        if text in got:
            return got
        assert proc.poll() is None, got
        time.sleep(0.05)
    raise AssertionError(f"{text!r} not in {path.read_text()!r}")


def test_a_served_run_streams_to_rerun_over_loopback(tmp_path):
    """`run --serve` with `--record`: Rerun's own client receives the stream (the viewer's
    `--save` mode, a headless client), and it holds the layout and the same entities as the
    file written at the same time."""
    port = _free_port()
    rrd, got = tmp_path / "file.rrd", tmp_path / "live.rrd"
    err = tmp_path / "run.err"
    env = dict(os.environ, RERUN_ANALYTICS="0")
    with open(err, "w") as e, open(tmp_path / "run.out", "w") as o:
        run = subprocess.Popen(
            [sys.executable, "-m", "skyfleet", "run", "--scheme", "greedy", "--slots", "30",
             "--serve", str(port), "--record", str(rrd), "--json"],
            stdout=o, stderr=e, cwd=ROOT, env=env,
        )  # fmt: skip
    try:
        text = _wait_for(err, "serving the run at", run, 120)
        url = f"rerun+http://127.0.0.1:{port}/proxy"
        assert f"rerun --connect {url}" in text
        recv = subprocess.Popen(
            [str(RERUN), "--port", str(_free_port()), "--save", str(got), url],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
        )  # fmt: skip
        _wait_for(err, "still serving", run, 120)
        assert json.loads((tmp_path / "run.out").read_text())["slots"] == 30
        assert rrd.exists()  # the file is written when the run ends, the server serves on
        time.sleep(1.0)
        run.send_signal(signal.SIGINT)
        assert run.wait(30) == 0
        assert recv.wait(30) == 0  # the stream ended: it saved what it got and stopped
    finally:
        for p in (run, locals().get("recv")):
            if p is not None and p.poll() is None:
                p.kill()
    n_bp, views, live = _read(got)
    _check_layout(n_bp, views, live, 20, chain=False)
    _, _, filed = _read(rrd)
    assert set(live) == set(filed)
    for path in ("/timeline/metrics/tcr", "/timeline/reputation/uav_7", "/world/uav/3"):
        column = "Points3D:positions" if path.startswith("/world") else "Scalars:scalars"
        a, b = _values(live, path, column), _values(filed, path, column)
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]), path


@pytest.mark.parametrize(
    "args,fragment",
    [
        (["--serve", "x"], "--serve = 'x': expected a positive integer"),
        (["--serve", "70000"], "--serve = 70000: expected a port number (1-65535)"),
        (["--record", "a.txt"], "--record = 'a.txt': expected a file name ending in .rrd"),
    ],
)
def test_bad_options_are_one_line(cli, args, fragment):
    r = cli("run", "--slots", "2", *args)
    assert r.returncode == 2 and fragment in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr


def test_a_taken_port_is_one_line(cli):
    with socket.socket() as s:
        s.bind(("0.0.0.0", 0))
        s.listen()
        port = s.getsockname()[1]
        r = cli("run", "--slots", "2", "--serve", str(port))
    assert r.returncode == 2, r.stderr
    assert f"--serve = {port}: cannot listen there" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_viewer_without_a_display_is_one_line_and_the_run_goes_on(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    if sys.platform != "linux":
        pytest.skip("the display check is Linux's")
    r = subprocess.run(
        [sys.executable, "-m", "skyfleet", "run", "--slots", "5", "--viewer", "--json"],
        capture_output=True, text=True, cwd=ROOT, env=env, timeout=120,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["slots"] == 5
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "--viewer: no display here" in lines[0], r.stderr
