"""One full MADDPG update of all N agents: the paper-spec layout looped per agent in Python
(Algorithm 1: N separate actors and critics, a minibatch per agent, N target actors queried for
every critic) against skyfleet's batched `HybridMADDPG.update` (agents stacked in one tensor;
per-agent networks, and shared networks with an agent id). Prints updates/s for each and the
ratio, the same for the training recipe's learner (shared, twin critics, policy delay 2: the
reference path, the default one, and the default with `brain.matmul = "bfloat16"`; with
`--compile` both of the latter also through `torch.compile`, `brain.compile = true`), then
the end-to-end training throughput (env steps/s, updates included) of the `train_baseline`
recipe, and the numpy actor's time per decision.

    python benchmarks/update_throughput.py [--n 20] [--batch 1024] [--hidden 256,256,128]
        [--seconds 10] [--threads 1] [--recipe-only] [--compile] [--profile] [--json]

Figures, not asserts: CPU-bound and sensitive to other load on the machine.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import copy  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
from torch import nn  # noqa: E402
from torch.nn import functional as F  # noqa: E402

from skyfleet.brain.hybrid_maddpg import HybridMADDPG, LearnerSpec  # noqa: E402
from skyfleet.brain.networks import gumbel_softmax_st  # noqa: E402
from skyfleet.brain.replay import Replay, ReplaySpec  # noqa: E402


def mlp(d_in: int, hidden: tuple[int, ...], d_out: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip((d_in, *hidden), hidden, strict=False):
        layers += [nn.Linear(a, b), nn.ReLU()]
    layers.append(nn.Linear(hidden[-1], d_out))
    return nn.Sequential(*layers)


class LoopActor(nn.Module):
    """Dual-head actor as one agent's own nn.Module (the paper's layout)."""

    def __init__(self, d: int, a: int, hidden: tuple[int, ...]) -> None:
        super().__init__()
        self.enc = nn.Sequential(mlp(d, hidden[:-1], hidden[-1]), nn.ReLU())
        self.disc = nn.Linear(hidden[-1], a)
        self.cont = mlp(hidden[-1] + a, (hidden[-1],), 4)

    def forward(self, o, mask, temperature=None):
        h = self.enc(o)
        logits = self.disc(h).masked_fill(mask == 0, -1e9)
        if temperature is None:
            oh = F.one_hot(logits.argmax(-1), logits.shape[-1]).float()
        else:
            oh = gumbel_softmax_st(logits, temperature)
        return torch.cat([oh, torch.tanh(self.cont(torch.cat([h, oh], -1)))], -1)


class LoopMADDPG:
    """Algorithm 1 written the direct way: for each agent n, sample, target with all N target
    actors, critic step on (o, a) of all agents, actor step, then soft updates."""

    def __init__(self, n, d, s, a, hidden, gamma=0.99, tau=0.01):
        self.n, self.gamma, self.tau = n, gamma, tau
        d_c = n * d + n * (a + 4)  # the paper's critic input: all observations and actions
        self.actors = [LoopActor(d, a, hidden) for _ in range(n)]
        self.critics = [mlp(d_c, hidden, 1) for _ in range(n)]
        self.actors_t = [copy.deepcopy(x) for x in self.actors]
        self.critics_t = [copy.deepcopy(x) for x in self.critics]
        self.opt_a = [torch.optim.Adam(x.parameters(), 1e-4) for x in self.actors]
        self.opt_c = [torch.optim.Adam(x.parameters(), 1e-3) for x in self.critics]

    def update(self, replay: Replay, batch: int, rng) -> None:
        n = self.n
        for i in range(n):
            b = {k: torch.from_numpy(v) for k, v in replay.sample(batch, rng).items()}
            o, o2 = b["obs"], b["next_obs"]
            act = torch.cat(
                [F.one_hot(b["target"], o.shape[-1] * 0 + b["mask"].shape[-1]).float(), b["u"]], -1
            )
            with torch.no_grad():
                a2 = torch.stack(
                    [self.actors_t[j](o2[:, j], b["next_mask"][:, j]) for j in range(n)], 1
                )
                y = b["reward"][:, i] + self.gamma * self.critics_t[i](
                    torch.cat([o2.flatten(1), a2.flatten(1)], -1)
                ).squeeze(-1)
            q = self.critics[i](torch.cat([o.flatten(1), act.flatten(1)], -1)).squeeze(-1)
            loss = F.mse_loss(q, y)
            self.opt_c[i].zero_grad()
            loss.backward()
            self.opt_c[i].step()
            a_i = self.actors[i](o[:, i], b["mask"][:, i], 1.0)
            joint = torch.cat([act[:, :i], a_i[:, None], act[:, i + 1 :]], 1)
            pl = -self.critics[i](torch.cat([o.flatten(1), joint.flatten(1)], -1)).mean()
            self.opt_a[i].zero_grad()
            pl.backward()
            self.opt_a[i].step()
        with torch.no_grad():
            for src, tgt in zip(
                self.actors + self.critics, self.actors_t + self.critics_t, strict=True
            ):
                for p, pt in zip(src.parameters(), tgt.parameters(), strict=True):
                    pt.lerp_(p, self.tau)


def filled_replay(n, d, s, a, size=4096, seed=0) -> Replay:
    rng = np.random.default_rng(seed)
    rep = Replay(ReplaySpec(size, n, d, s, a))
    rep.obs[:] = rng.normal(size=rep.obs.shape)
    rep.next_obs[:] = rng.normal(size=rep.obs.shape)
    rep.state[:] = rng.normal(size=rep.state.shape)
    rep.next_state[:] = rng.normal(size=rep.state.shape)
    rep.mask[:] = 1
    rep.next_mask[:] = 1
    rep.target[:] = rng.integers(0, a, rep.target.shape)
    rep.u[:] = rng.uniform(-1, 1, rep.u.shape)
    rep.reward[:] = rng.normal(size=rep.reward.shape)
    rep.size = size
    return rep


def rate(fn, seconds: float, clock=time.perf_counter) -> float:
    """Calls of fn per second of `clock` (wall time; `time.process_time`: this process's CPU
    time, which other work on a shared core does not inflate as much)."""
    fn()  # warm-up
    k, t0 = 0, clock()
    while clock() - t0 < seconds or k < 2:
        fn()
        k += 1
    return k / (clock() - t0)


def end_to_end(slots: int, reference: bool = False) -> dict:
    """Env steps/s of the training recipe (`train_baseline`), updates included."""
    from skyfleet.brain.training import TrainConfig, Trainer
    from skyfleet.config import load_scenario

    sc = load_scenario("train_baseline", [f"brain.warmup_steps={slots}"])
    tr = Trainer(sc, TrainConfig(episodes=2, episode_slots=slots, reference_update=reference), None)
    tr.run_episode()  # warm-up episode fills the replay
    t0, c0 = time.perf_counter(), time.process_time()
    tr.run_episode()
    dt, dc = time.perf_counter() - t0, time.process_time() - c0
    return {
        "env_steps_per_s": slots / dt,
        "env_steps_per_cpu_s": slots / dc,
        "slots": slots,
        "updates": tr.learner.updates,
    }


def recipe_learners(slots: int, seconds: float, rounds: int = 3, compile_: bool = False) -> dict:
    """Updates per CPU second of the `train_baseline` learner (its own shapes and batch, on a
    replay filled by one episode of the recipe), the reference path against the default one
    (first layers by parts, fused Adam), in alternating rounds so that both see one load.
    `compile_`: also the default path and bfloat16 under `torch.compile` (`brain.compile`),
    each one's compilation (its first updates) timed apart."""
    from skyfleet.brain.training import TrainConfig, Trainer
    from skyfleet.config import load_scenario

    sc = load_scenario("train_baseline", [f"brain.warmup_steps={slots}"])
    tr = Trainer(sc, TrainConfig(episodes=1, episode_slots=slots), None)
    tr.run_episode()
    batch, rng = sc.brain.batch_size, np.random.default_rng(0)
    spec = tr.learner.spec
    learners = {
        "reference": HybridMADDPG(dataclasses.replace(spec, factored=False, fused_adam=False)),
        "factored": HybridMADDPG(dataclasses.replace(spec, factored=True, fused_adam=True)),
        "bfloat16": HybridMADDPG(
            dataclasses.replace(spec, factored=True, fused_adam=True, matmul="bfloat16")
        ),
    }
    out: dict = {"batch": batch, "hidden": list(sc.brain.hidden)}
    for name, matmul in (("compiled", "float32"), ("bfloat16_compiled", "bfloat16")):
        if not compile_:
            break
        lr = HybridMADDPG(dataclasses.replace(spec, factored=True, matmul=matmul, compile=True))
        c0, w0 = time.process_time(), time.perf_counter()
        for _ in range(2 * spec.policy_delay):  # both branches of the policy delay compile
            lr.update(tr.replay.sample(batch, rng), 1.0)
        out[f"{name}_compile_cpu_s"] = time.process_time() - c0
        out[f"{name}_compile_wall_s"] = time.perf_counter() - w0
        learners[name] = lr
    runs: dict[str, list[float]] = {k: [] for k in learners}
    for _ in range(rounds):
        for k, lr in learners.items():
            runs[k].append(
                rate(
                    lambda lr=lr: lr.update(tr.replay.sample(batch, rng), 1.0),
                    seconds / rounds,
                    time.process_time,
                )
            )
    for k in learners:
        out[f"{k}_updates_per_s"] = float(np.median(runs[k]))
    out["ratio"] = out["factored_updates_per_s"] / out["reference_updates_per_s"]
    out["ratio_bfloat16"] = out["bfloat16_updates_per_s"] / out["factored_updates_per_s"]
    if compile_:
        out["ratio_compiled"] = out["compiled_updates_per_s"] / out["factored_updates_per_s"]
        out["ratio_bfloat16_compiled"] = (
            out["bfloat16_compiled_updates_per_s"] / out["bfloat16_updates_per_s"]
        )
    out["learners"], out["replay"] = learners, tr.replay
    return out


def profile_table(lr: HybridMADDPG, replay: Replay, batch: int, updates: int = 20) -> str:
    """torch.profiler's self-CPU table of `updates` updates (the top 15 ops)."""
    from torch.profiler import ProfilerActivity, profile

    rng = np.random.default_rng(1)
    lr.update(replay.sample(batch, rng), 1.0)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(updates):
            lr.update(replay.sample(batch, rng), 1.0)
    return prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=15)


def decision_time(n, d, a, hidden, reps=2000) -> float:
    from skyfleet.brain.export import ControlDecoding, NumpyActor

    spec = LearnerSpec(
        n, d, n * 11, a, hidden=hidden, share_actor=True, share_critic=False, slot_actor=False
    )
    lr = HybridMADDPG(spec)
    arrays = {k: v.detach().numpy() for k, v in lr.actor.state_dict().items()}
    dec = ControlDecoding(25.0, 0.01, 0.1, 0.1, 2e9, 5)
    actor = NumpyActor(
        arrays,
        {
            "format": "skyfleet-actor/1",
            "n_agents": n,
            "obs_dim": d,
            "n_targets": a,
            "n_controls": 4,
            "share_actor": True,
            "discrete_only": False,
            "zero_features": [],
            "decoding": dec.__dict__,
        },
    )
    o = np.random.default_rng(0).normal(size=d).astype(np.float32)
    actor(o)
    t0 = time.perf_counter()
    for _ in range(reps):
        actor(o)
    return (time.perf_counter() - t0) / reps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--obs", type=int, default=62, help="observation size (baseline: 62)")
    ap.add_argument("--targets", type=int, default=7, help="K + 1 (baseline: 7)")
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--hidden", default="256,256,128")
    ap.add_argument("--seconds", type=float, default=10.0, help="time per measurement")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--e2e-slots", type=int, default=200)
    ap.add_argument(
        "--recipe-only",
        action="store_true",
        help="only the train_baseline learner and end-to-end figures (new against old)",
    )
    ap.add_argument("--profile", action="store_true", help="print the update's op profile")
    ap.add_argument(
        "--compile", action="store_true", help="also the default path under torch.compile"
    )
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    hidden = tuple(int(x) for x in args.hidden.split(","))
    n, d, a = args.n, args.obs, args.targets
    s = n * 11
    rep = filled_replay(n, d, s, a)
    rng = np.random.default_rng(0)
    out = {
        "n": n,
        "batch": args.batch,
        "hidden": list(hidden),
        "threads": args.threads,
        "device": "cpu",
        "torch": torch.__version__,
    }
    rec = recipe_learners(args.e2e_slots, args.seconds, compile_=args.compile)
    learners, replay = rec.pop("learners"), rec.pop("replay")
    out["recipe"] = rec
    out["end_to_end_reference"] = end_to_end(args.e2e_slots, reference=True)
    out["end_to_end"] = end_to_end(args.e2e_slots)
    if args.profile:
        for k, lr in learners.items():
            print(f"update profile, {k} path:")
            print(profile_table(lr, replay, rec["batch"]))
    if not args.recipe_only:
        paper_scale(out, args, n, d, s, a, hidden, rep, rng)
    if args.json:
        print(json.dumps(out))
        return
    show(out, args, n, hidden)


def paper_scale(out, args, n, d, s, a, hidden, rep, rng) -> None:
    """The paper-scale learners (per-agent loop, batched, shared, shared TD3)."""
    loop = LoopMADDPG(n, d, s, a, hidden)
    out["loop_updates_per_s"] = rate(lambda: loop.update(rep, args.batch, rng), args.seconds)
    recipe = {"twin_critics": True, "target_noise": 0.2, "policy_delay": 2, "hover": True}
    for name, shared, extra in (
        ("batched", False, {}),
        ("batched_shared", True, {}),
        ("batched_shared_td3", True, recipe),
    ):
        spec = LearnerSpec(
            n, d, s, a, hidden=hidden, share_actor=shared, share_critic=shared, slot_actor=False
        )
        lr = HybridMADDPG(dataclasses.replace(spec, **extra))
        out[f"{name}_updates_per_s"] = rate(
            lambda lr=lr: lr.update(rep.sample(args.batch, rng), 1.0), args.seconds
        )
    out["ratio_batched_vs_loop"] = out["batched_updates_per_s"] / out["loop_updates_per_s"]
    out["ratio_shared_vs_loop"] = out["batched_shared_updates_per_s"] / out["loop_updates_per_s"]
    out["ratio_td3_vs_loop"] = out["batched_shared_td3_updates_per_s"] / out["loop_updates_per_s"]
    out["numpy_actor_decision_ms"] = 1e3 * decision_time(n, d, a, hidden)


def show(out: dict, args, n: int, hidden: tuple[int, ...]) -> None:
    r = out["recipe"]
    print(
        f"train_baseline's learner (batch {r['batch']}, hidden {tuple(r['hidden'])}, "
        f"{args.threads} thread(s), CPU):"
    )
    print(f"  reference path     {r['reference_updates_per_s']:8.2f} updates per CPU s")
    print(
        f"  default path       {r['factored_updates_per_s']:8.2f} updates per CPU s"
        f"  (x{r['ratio']:.2f})"
        "  (first layers by parts, fused Adam)"
    )
    print(
        f"  bfloat16 matmuls   {r['bfloat16_updates_per_s']:8.2f} updates per CPU s"
        f'  (x{r["ratio_bfloat16"]:.2f} of the default)  (brain.matmul = "bfloat16")'
    )
    for name, label, base in (
        ("compiled", "torch.compile     ", "the default"),
        ("bfloat16_compiled", "bfloat16, compiled", "bfloat16"),
    ):
        if f"{name}_updates_per_s" in r:
            print(
                f"  {label} {r[f'{name}_updates_per_s']:8.2f} updates per CPU s"
                f"  (x{r[f'ratio_{name}']:.2f} of {base}; compiling took"
                f" {r[f'{name}_compile_cpu_s']:.1f} s CPU, {r[f'{name}_compile_wall_s']:.1f} s"
                " wall first)"
            )
    e0, e1 = out["end_to_end_reference"], out["end_to_end"]
    print(
        f"end-to-end training (train_baseline, {e1['slots']}-slot episode): "
        f"{e0['env_steps_per_s']:.1f} env steps/s reference, {e1['env_steps_per_s']:.1f} default"
        f"  (x{e1['env_steps_per_s'] / e0['env_steps_per_s']:.2f}); per CPU s "
        f"{e0['env_steps_per_cpu_s']:.1f} and {e1['env_steps_per_cpu_s']:.1f}"
        f"  (x{e1['env_steps_per_cpu_s'] / e0['env_steps_per_cpu_s']:.2f})"
    )
    if "loop_updates_per_s" not in out:
        return
    print(
        f"one update of all {n} agents, batch {args.batch}, hidden {hidden}, "
        f"{args.threads} thread(s), CPU"
    )
    print(f"  paper-spec per-agent loop   {out['loop_updates_per_s']:8.3f} updates/s")
    print(
        f"  batched, per-agent nets     {out['batched_updates_per_s']:8.3f} updates/s"
        f"  (x{out['ratio_batched_vs_loop']:.2f})"
    )
    print(
        f"  batched, shared nets + id   {out['batched_shared_updates_per_s']:8.3f} updates/s"
        f"  (x{out['ratio_shared_vs_loop']:.2f})"
    )
    print(
        f"  shared + twin critics, d=2  {out['batched_shared_td3_updates_per_s']:8.3f} updates/s"
        f"  (x{out['ratio_td3_vs_loop']:.2f})  (train_baseline's learner)"
    )
    print(f"numpy actor, one decision ({hidden}): {out['numpy_actor_decision_ms']:.3f} ms")


if __name__ == "__main__":
    main()
