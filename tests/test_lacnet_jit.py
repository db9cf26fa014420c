"""The compiled loops against the same Python functions uncompiled (`SKYFLEET_JIT=0`): over 200
slots of a moving fleet under attack, every per-slot figure of the single and the batched env
agrees to 1e-9 relative (numba's libm and numpy's vector loops may differ in the last bit, so
not bit for bit), and the discrete outcomes (masks, how many tasks) are equal."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from skyfleet.jit import JIT_ENV

ROOT = Path(__file__).resolve().parents[1]
SLOTS = 200

RUN = """
import sys
import numpy as np
from skyfleet.comms import channel
from skyfleet.lacnet import kernels
from skyfleet.lacnet.env import make_env
from skyfleet.lacnet.vec import make_vec_env

over = {"sim.slots": SLOTS, "flight.trajectory": "velocity", "trust.enabled": True,
        "trust.engine": "closed_form"}
single = make_env("high_threat", seed=21, **over)
vec = make_vec_env("high_threat", num_envs=3, seed=40, **over)
out = {"compiled": np.array([hasattr(channel.a2g_links, "py_func"), kernels.rate is not None])}
rng = np.random.default_rng(7)
for name, env in (("single", single), ("vec", vec)):
    env.reset_arrays(21 if name == "single" else 40)
    shape = (env.n,) if name == "single" else (3, env.n)
    rows = {"reward": [], "obs": [], "mask": [], "pos": [], "score": [], "figures": []}
    for _ in range(SLOTS):
        target = rng.integers(0, env.k + 1, shape)
        lo, hi = env.control_low, env.control_high
        control = lo + (hi - lo) * rng.random((*shape, 4))
        rows["reward"].append(env.step_arrays(target, control))
        rows["obs"].append(env.observations)
        rows["mask"].append(env.action_mask)
        rows["pos"].append(env.fleet.pos_enu_m if name == "single" else env.pos_enu_m)
        rows["score"].append(env.chain.score if name == "single" else env.score)
        summ = [env.summary()] if name == "single" else env.summary()
        rows["figures"].append([[v for k, v in sorted(s.items()) if isinstance(v, (int, float))
                                 and not isinstance(v, bool)] for s in summ])
    for key, v in rows.items():
        out[f"{name}_{key}"] = np.array(v, dtype=float)
np.savez(sys.argv[1], **out)
""".replace("SLOTS", str(SLOTS))


def _run(tmp_path: Path, jit: str) -> dict[str, np.ndarray]:
    path = tmp_path / f"jit{jit}.npz"
    env = {**os.environ, JIT_ENV: jit, "PYTHONPATH": str(ROOT)}
    r = subprocess.run(
        [sys.executable, "-c", RUN, str(path)], env=env, capture_output=True, text=True, cwd=ROOT
    )
    assert r.returncode == 0, r.stderr
    with np.load(path) as f:
        return dict(f)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("jit")
    return _run(tmp, "1"), _run(tmp, "0")


def test_the_runs_are_the_compiled_and_the_python_loops(runs):
    on, off = runs
    pytest.importorskip("numba")
    assert on["compiled"].tolist() == [1.0, 1.0] and off["compiled"].tolist() == [0.0, 0.0]


@pytest.mark.parametrize("name", ["single", "vec"])
def test_compiled_and_uncompiled_agree_to_1e_9_on_every_per_slot_figure(runs, name):
    on, off = runs
    for key in ("reward", "obs", "pos", "score", "figures"):
        a, b = on[f"{name}_{key}"], off[f"{name}_{key}"]
        assert a.shape == b.shape and a.shape[0] == SLOTS, key
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=0.0, err_msg=key)
    np.testing.assert_array_equal(on[f"{name}_mask"], off[f"{name}_mask"])
    # the figures are the summary's numbers slot by slot: tasks, completions, attacks
    fig = on[f"{name}_figures"]
    assert fig.shape[-1] > 10 and (fig[-1] != fig[0]).sum() > 10
