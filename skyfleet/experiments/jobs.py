"""What each experiment runs: its scenario points, schemes and seeds, as a list of `Job`s.

A job of `compare`, `ablation` or a sweep is one `run_episode` of one (scheme, scenario point,
seed) — exactly what ``skyfleet run --scheme S --scenario … --seed N --json`` measures, with
the chain on only for schemes that use it (`Scheme.uses_chain`) — and its result is one CSV
row. A job of `convergence` is one training run of one (learned scheme, scenario, seed): the
`train_baseline` recipe applied to the scenario plus the scheme's own changes
(`skyfleet.brain.policy.LEARNED`), i.e. ``skyfleet train --scenario … --scheme S --seed N``
with the recipe's values; its result is the run's per-episode log. `run_job` is a plain
function of a picklable `Job`, so a process pool (or, later, a cluster) can run it.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from skyfleet.config import Scenario, load_scenario, load_sweep, replace
from skyfleet.errors import UsageError

DEFAULT_SCHEMES = (
    "random",
    "local",
    "greedy",
    "gto",
    "flao",
    "drl-nobc",
    "bc-madrl",
    "no-agentic",
    "skychain",
)
"""The comparison: the home-made references, the paper's comparison schemes (MADDPG is in
the convergence comparison only, as in the paper) and SkyChain."""

PAPER_SEVERITY = ("no-chain", "no-trust-reward", "no-hybrid", "no-agentic")
"""SkyChain's four ablations in the paper's order of severity (most severe first)."""

ABLATION_SCHEMES = ("skychain", *PAPER_SEVERITY)
"""SkyChain and its four ablations."""

CONVERGENCE_SCHEMES = ("skychain", "drl-nobc", "maddpg")
"""The paper's convergence figure's three learners."""


@dataclass(frozen=True)
class Experiment:
    help: str
    sweep: str | None = None
    """The shipped sweep file (`skyfleet scenario sweep NAME`) whose axis and values it runs."""
    schemes: tuple[str, ...] = DEFAULT_SCHEMES
    """Its schemes when `--schemes` is not given."""
    trains: bool = False
    """Its jobs are training runs (learned schemes only), not episodes of a scheme."""


EXPERIMENTS: dict[str, Experiment] = {
    "compare": Experiment("every given scheme in one scenario"),
    "ablation": Experiment(
        "the ablation tables: skychain against its ablations in one scenario",
        schemes=ABLATION_SCHEMES,
    ),
    "convergence": Experiment(
        "the convergence figure: episode reward while training, per learned scheme, over seeds",
        schemes=CONVERGENCE_SCHEMES,
        trains=True,
    ),
    "sweep-agents": Experiment("Figs. 3a-6a: number of aircraft N", "n_uav"),
    "sweep-arrival": Experiment("Figs. 3b-6b: task arrival rate λ", "arrival_rate"),
    "sweep-density": Experiment("Figs. 3c-6c: computation density C, cycles/bit", "density"),
}

DEFAULT_CACHE = Path("results") / "policies"
"""Where trained policies are kept between runs (`--cache`)."""

QUICK: dict[str, Any] = {"sim.slots": 1000, "trust.engine": "closed_form"}
"""The `--quick` profile: 1000 slots (of the scenario's 2000) and the closed-form chain."""

TRAIN_EPISODES = 300
"""Training episodes of a convergence run: the recipe's (the bundled policies' budget)."""

QUICK_TRAIN_EPISODES = 50
"""Training episodes of a convergence run under `--quick`."""

QUICK_TRAIN_SETS = (
    "brain.update_every=4",
    "brain.num_envs=1",
    "brain.warmup_steps=500",
    "brain.critic_warmup=100",
    "brain.anneal_episodes=25",
)
"""`--quick` shortens the recipe's warm-ups and annealing to fit 50 episodes: exploration
500 env steps (1000), critic-only updates 100, temperature and noise annealed over 25
episodes (150), so the actor learns from episode 6 (the recipe: 31) and explores at its final
level for the last half. It keeps the update rate the recipe had before its speed-up, an
update round every 4 transitions on one env (the recipe: every 16, four episodes side by
side): the sparser updates reach as high a plateau in 300 episodes, but learn less in the
first hundred (docs/brain.md, "Training speed"), which is all a quick run has. The resolved
values are the quick profile's before the recipe changed, so its runs are too."""

NOT_METRICS = frozenset({"wall_s", "seed", "slots", "slot_s", "c5_reliability"})
"""Numeric keys of `run --json` that are not measurements (or not reproducible: wall time)."""

FIRST_SEED = 1
"""Seeds run are FIRST_SEED … FIRST_SEED + K − 1."""


@dataclass(frozen=True)
class Job:
    index: int
    scheme: str
    scenario: Scenario
    seed: int
    value: Any = None
    """The sweep axis's value at this point (None for compare)."""
    policy: str | None = None
    """The policy argument of a learned scheme (None for a fixed one)."""
    episodes: int | None = None
    """Training episodes of a training job (None: an episode job)."""
    train_to: str | None = None
    """A policy-training job: the cache file its actor goes to (its row carries the exported
    actor as `actor_npz` bytes; the driver writes the file, so workers on other machines
    need no shared disk for it). None: a convergence job (curve only)."""


@dataclass
class Plan:
    experiment: str
    scenario: str
    axis: str | None
    values: list[Any]
    schemes: list[str]
    seeds: list[int]
    quick: bool
    jobs: list[Job] = field(default_factory=list)
    trainings: list[Job] = field(default_factory=list)
    """Policies to train before `jobs` run (not under --quick; none already cached)."""
    cached: int = 0
    """Trained policies the jobs use that were found in the cache."""
    cached_rows: dict[int, dict[str, Any]] = field(default_factory=dict)
    """Convergence rows read from the cache, by job index: those jobs are not run."""


def _scheme(name: str, policy: str | None):
    from skyfleet.brain.schemes import make_scheme

    return make_scheme(name, policy=policy) if policy is not None else make_scheme(name)


def scheme_policies(
    schemes: list[str], policies: dict[str, str]
) -> dict[str, tuple[str | None, bool]]:
    """Per scheme, (its policy argument, whether it uses the chain): learned schemes take the
    given policy, else their bundled one. Each scheme is built once here, so a bad name,
    path or file fails before any job runs."""
    from skyfleet.brain.schemes import scheme_class, scheme_names

    known = scheme_names()
    for name in [*schemes, *policies]:
        if name not in known:
            raise UsageError(f"scheme {name!r}: expected one of {', '.join(known)}")
    out: dict[str, tuple[str | None, bool]] = {}
    for name in schemes:
        pol = None
        if getattr(scheme_class(name), "needs_policy", False):
            pol = policies.get(name, "bundled")
        elif name in policies:
            raise UsageError(f"--policy {name}=…: scheme {name!r} takes no trained weights")
        out[name] = (pol, bool(_scheme(name, pol).uses_chain))
    return out


def points(experiment: str, scenario: str, overrides: list[str]) -> tuple[str | None, list]:
    """(axis label, [(value, Scenario)]) of an experiment: compare has one point (value None);
    a sweep applies its shipped axis and values to `scenario`."""
    exp = EXPERIMENTS[experiment]
    if exp.sweep is None:
        return None, [(None, load_scenario(scenario, overrides))]
    label, pts = load_sweep(exp.sweep)
    keys = label.split("+")
    out = []
    for value, _ in pts:
        sets = [f"{k}={value!r}" for k in keys]
        out.append((value, load_scenario(scenario, [*overrides, *sets])))
    return label, out


def train_scenario(scenario: str, scheme: str, overrides: list[str], quick: bool) -> Scenario:
    """What a convergence job trains on: `scenario` with the `train_baseline` recipe's values,
    the scheme's own changes, the quick profile's when `quick`, then the user's `--set`."""
    from skyfleet.brain.policy import LEARNED, TRAIN_RECIPE
    from skyfleet.config import scenario_overrides

    sets = [*scenario_overrides(TRAIN_RECIPE), *LEARNED[scheme].train_sets]
    return load_scenario(scenario, [*sets, *(QUICK_TRAIN_SETS if quick else ()), *overrides])


def plan_convergence(
    plan: Plan,
    scenario: str,
    overrides: list[str],
    policies: dict,
    episodes: int | None,
    cache: Path,
) -> Plan:
    """The training jobs of `convergence`, in a fixed order (scheme, seed); `episodes` None:
    the recipe's (`TRAIN_EPISODES`, `QUICK_TRAIN_EPISODES` under --quick). Without --quick a
    run is the policy training of the other experiments (same scenario, seed, recipe): it
    goes to the same cache file, with its log beside it (`log_file`), and a run whose policy
    and log are both cached is read, not trained (`Plan.cached_rows`)."""
    from skyfleet.brain.policy import LEARNED

    for name in plan.schemes:
        if name not in LEARNED:
            raise UsageError(
                f"scheme {name!r}: convergence trains learned schemes ({', '.join(LEARNED)})"
            )
    if policies:
        raise UsageError("--policy: convergence trains its own policies")
    if episodes is None:
        episodes = QUICK_TRAIN_EPISODES if plan.quick else TRAIN_EPISODES
    for name in plan.schemes:
        sc = train_scenario(scenario, name, overrides, plan.quick)
        for seed in plan.seeds:
            to = None if plan.quick else str(policy_file(cache, owner(name), sc, seed, episodes))
            job = Job(len(plan.jobs), name, sc, seed, None, None, episodes, to)
            plan.jobs.append(job)
            row = None if to is None else cached_log(to)
            if row is not None:
                plan.cached_rows[job.index] = {**row, "scheme": name}
    plan.cached = len(plan.cached_rows)
    return plan


def owner(scheme: str) -> str:
    """The learned scheme whose name a trained policy is kept under: schemes of one recipe
    (no-chain is drl-nobc) share one policy, the first one's in `LEARNED`."""
    from skyfleet.brain.policy import LEARNED

    sets = LEARNED[scheme].train_sets
    return next(n for n, spec in LEARNED.items() if spec.train_sets == sets)


def log_file(policy: str | Path) -> Path:
    """The training run's row (its log, `curve`) kept beside a cached policy file."""
    return Path(policy).with_suffix(".log.json")


def cached_log(policy: str | Path) -> dict[str, Any] | None:
    """The cached row of a training run whose policy and log are both in the cache, else
    None (a policy cached before logs were kept is trained again by convergence)."""
    log = log_file(policy)
    if not (Path(policy).is_file() and log.is_file()):
        return None
    return json.loads(log.read_text("utf-8"))


def plan_experiment(
    experiment: str,
    scenario: str = "baseline",
    schemes: list[str] | None = None,
    seeds: int = 5,
    quick: bool = False,
    overrides: list[str] | None = None,
    policies: dict[str, str] | None = None,
    episodes: int | None = None,
    cache: str | Path = DEFAULT_CACHE,
) -> Plan:
    """Every job of an experiment, in a fixed order (point, scheme, seed). Without `quick`,
    each learned scheme given no policy flies the policy trained for its (training scenario,
    seed) — from `cache`, or trained first (`Plan.trainings`, `plan_training`). `episodes`:
    the training episodes of those runs and of convergence's (None: the recipe's); the quick
    profile of any other experiment flies bundled policies and refuses it."""
    if experiment not in EXPERIMENTS:
        raise UsageError(f"experiment {experiment!r}: expected one of {', '.join(EXPERIMENTS)}")
    if seeds < 1:
        raise UsageError(f"--seeds = {seeds}: expected a positive integer")
    exp = EXPERIMENTS[experiment]
    schemes = list(exp.schemes if schemes is None else schemes)
    if not schemes:
        raise UsageError("--schemes: expected at least one scheme")
    if len(set(schemes)) != len(schemes):
        raise UsageError(f"--schemes = {','.join(schemes)}: a scheme is named twice")
    seed_list = list(range(FIRST_SEED, FIRST_SEED + seeds))
    if episodes is not None and quick and not exp.trains:
        raise UsageError(
            f"--episodes: {experiment} --quick trains nothing (it flies the bundled policies)"
        )
    if exp.trains:
        name = load_scenario(scenario, list(overrides or [])).name
        plan = Plan(experiment, name, None, [None], schemes, seed_list, quick)
        sets = list(overrides or [])
        return plan_convergence(plan, scenario, sets, policies or {}, episodes, Path(cache))
    from skyfleet.brain.policy import LEARNED

    policies = policies or {}
    trained = [] if quick else [n for n in schemes if n in LEARNED and n not in policies]
    of = scheme_policies([n for n in schemes if n not in trained], policies)
    of.update({n: (None, LEARNED[n].uses_chain) for n in trained})
    axis, pts = points(experiment, scenario, list(overrides or []))
    plan = Plan(experiment, pts[0][1].name, axis, [v for v, _ in pts], schemes, seed_list, quick)
    found: set[str] = set()
    for value, sc in pts:
        if quick:
            sc = replace(sc, **QUICK)
        for name in schemes:
            pol, uses_chain = of[name]
            on = sc.trust.enabled and uses_chain
            s = sc if on == sc.trust.enabled else replace(sc, **{"trust.enabled": on})
            if name in trained:  # trained at the point's N, the scenario's other values
                sets = [*(overrides or []), f"n_uav={sc.n_uav}"]
                train_sc = train_scenario(scenario, name, sets, False)
            for seed in seed_list:
                if name in trained:
                    pol = plan_training(plan, name, train_sc, seed, episodes, Path(cache), found)
                plan.jobs.append(Job(len(plan.jobs), name, s, seed, value, pol))
    plan.cached = len(found)
    return plan


def policy_file(cache: Path, scheme: str, train_sc: Scenario, seed: int, episodes: int) -> Path:
    """Where the policy of one (scheme, training scenario, seed, recipe) is cached. The recipe
    hash covers everything that makes the policy: the training scenario's TOML (the recipe,
    the scheme's changes, the user's `--set`, N), the episode count and the actor format."""
    from skyfleet.brain.export import FORMAT
    from skyfleet.config import scenario_to_toml

    recipe = f"{scenario_to_toml(train_sc)}\nepisodes = {episodes}\nformat = {FORMAT}\n"
    digest = hashlib.sha256(recipe.encode()).hexdigest()[:12]
    return cache / f"{scheme}_{train_sc.name}_n{train_sc.n_uav}_seed{seed}_{digest}.npz"


def plan_training(
    plan: Plan,
    scheme: str,
    train_sc: Scenario,
    seed: int,
    episodes: int | None,
    cache: Path,
    found: set[str],
) -> str:
    """The cached policy file of (scheme, train_sc, seed): a training job is added to
    `plan.trainings` unless the file exists or another job already trains it (schemes of one
    recipe, such as no-chain and drl-nobc, share it). The training
    seed is the evaluation seed; N is the point's (a sweep over N trains at each N), every
    other sweep axis keeps the scenario's value (one policy serves every point)."""

    n_ep = TRAIN_EPISODES if episodes is None else episodes
    scheme = owner(scheme)
    path = str(policy_file(cache, scheme, train_sc, seed, n_ep))
    if Path(path).is_file():
        found.add(path)
    elif all(j.train_to != path for j in plan.trainings):
        plan.trainings.append(
            Job(len(plan.trainings), scheme, train_sc, seed, None, None, n_ep, path)
        )
    return path


def flat_stats(stats: dict[str, Any] | None) -> dict[str, Any]:
    """A scheme's `stats()` as CSV columns `stats_<key>`."""
    return {f"stats_{k}": v for k, v in (stats or {}).items()}


def run_job(job: Job) -> dict[str, Any]:
    """Run one job: a training run for a convergence job (`run_training`), else one episode
    (`run_one_episode`)."""
    return run_one_episode(job) if job.episodes is None else run_training(job)


CURVE_SKIP = ("wall_s",)
"""Columns of a training log left out of a convergence row (wall time: not reproducible)."""


def run_training(job: Job) -> dict[str, Any]:
    """Train `job.episodes` episodes of the job's scheme on its scenario with its seed (no
    files written) and return the row: the job's columns, "status" "ok", the last episode's
    metrics (what the progress line shows), "train_wall_s" and "curve" — the training log, one
    dict per episode (the `train.csv` columns, wall time left out)."""
    from skyfleet.brain.training import TrainConfig, Trainer

    tr = Trainer(job.scenario, TrainConfig(episodes=job.episodes, seed=job.seed), None)
    log = tr.run()
    last = log[-1]
    extra: dict[str, Any] = {}
    if job.train_to is not None:
        from skyfleet.brain.export import actor_bytes
        from skyfleet.brain.policy import actor_arrays

        extra["actor_npz"] = actor_bytes(*actor_arrays(tr.checkpoint()))
    return {
        "scheme": job.scheme,
        "scenario": job.scenario.name,
        "seed": job.seed,
        "value": None,
        "engine": job.scenario.trust.engine if job.scenario.trust.enabled else "none",
        "status": "ok",
        "episodes": job.episodes,
        "tcr": last["tcr"],
        "delay_s": last["delay_s"],
        "train_wall_s": sum(r["wall_s"] for r in log),
        "curve": [{k: v for k, v in r.items() if k not in CURVE_SKIP} for r in log],
        **extra,
    }


BATCH_ENVS = 16
"""At most this many seeds of one (point, scheme, policy) run as one batched env."""


def batchable(job: Job) -> bool:
    """An episode job whose scheme acts on a whole batch (`acts_on_batches`: the stateless
    fixed schemes, no-agentic and the trained actors) and runs without the chain or with the
    closed form — what the batched env (`VecLacnetEnv`) runs."""
    from skyfleet.brain.schemes import scheme_class
    from skyfleet.lacnet.vec import supports

    if job.episodes is not None or not supports(job.scenario):
        return False
    return bool(getattr(scheme_class(job.scheme), "acts_on_batches", False))


def units(jobs: Sequence[Job]) -> list[list[int]]:
    """The jobs' indices as the units an executor runs: consecutive batchable jobs of one
    (scheme, scenario point, policy) whose seeds follow each other, up to `BATCH_ENVS`, make
    one unit (`run_unit` runs them as one batched env); every other job is a unit alone.
    Depends on the jobs only, never on the workers: equal plans give equal units."""
    out: list[list[int]] = []
    prev: Job | None = None
    for i, job in enumerate(jobs):
        ok = batchable(job)
        if (
            ok
            and prev is not None
            and len(out[-1]) < BATCH_ENVS
            and (job.scheme, job.policy, job.value) == (prev.scheme, prev.policy, prev.value)
            and job.seed == prev.seed + 1
            and job.scenario == prev.scenario
        ):
            out[-1].append(i)
        else:
            out.append([i])
        prev = job if ok else None
    return out


def run_unit(jobs: list[Job]) -> list[dict[str, Any]]:
    """The rows of one unit of `units`: one job as `run_job`, several as one batched env."""
    return [run_job(jobs[0])] if len(jobs) == 1 else run_batched_episodes(jobs)


def run_batched_episodes(jobs: list[Job]) -> list[dict[str, Any]]:
    """E episode jobs of one (scheme, point, policy) with seeds s, s+1, …, s+E−1 as one
    `VecLacnetEnv(rng="exact")`: env e is the single env of seed s + e, bit for bit, so each
    row is `run_one_episode`'s but for the metrics' float sums, which the batched env adds
    per env in one pass instead of numpy's pairwise order (equal to ~1e-12 relative)."""
    from skyfleet.brain.schemes import scheme_stats
    from skyfleet.lacnet.episode import run_episode
    from skyfleet.lacnet.vec import VecLacnetEnv

    job = jobs[0]
    seeds = [j.seed for j in jobs]
    if seeds != list(range(job.seed, job.seed + len(jobs))):
        raise ValueError(f"seeds {seeds}: a batched unit runs consecutive seeds")
    scheme = _scheme(job.scheme, job.policy)
    env = VecLacnetEnv(job.scenario, len(jobs), seed=job.seed, rng="exact")
    try:
        out = run_episode(env, scheme, job.seed)
    except UsageError as err:  # a policy whose shape does not fit this point
        return [_skipped(j, err) for j in jobs]
    stats = flat_stats(scheme_stats(scheme))
    return [_episode_row(j, o, stats) for j, o in zip(jobs, out, strict=True)]


def _job_columns(job: Job) -> dict[str, Any]:
    sc = job.scenario
    return {
        "scheme": job.scheme,
        "scenario": sc.name,
        "value": job.value,
        "seed": job.seed,
        "n_uav": sc.n_uav,
        "arrival_rate": sc.tasks.arrival_rate,
        "density_cycles_per_bit": (
            sc.tasks.density_min_cycles_per_bit + sc.tasks.density_max_cycles_per_bit
        )
        / 2.0,
        "engine": sc.trust.engine if sc.trust.enabled else "none",
        "policy": job.policy or "",
    }


def _skipped(job: Job, err: UsageError) -> dict[str, Any]:
    """The row of a job whose policy does not fit its point: its columns and why."""
    return {**_job_columns(job), "status": f"skipped: {err}"}


def _episode_row(job: Job, out: dict[str, Any], stats: dict[str, Any]) -> dict[str, Any]:
    """A job's row from its episode's summary: the job's columns, "ok", the summary's scalars
    (not the wall time), the scheme's stats."""
    row = {**_job_columns(job), "status": "ok"}
    for k, v in out.items():
        if k in ("wall_s", "nodes", "engine") or isinstance(v, dict | list):
            continue
        row[k] = v
    row.update(stats)
    return row


def run_one_episode(job: Job) -> dict[str, Any]:
    """Run one episode job and return its row: the job's columns, "status" ("ok", or "skipped:
    why" when a learned scheme's policy does not fit the point, e.g. another N) and the scalar
    keys of `run --json` (no wall time: rows of equal jobs are equal)."""
    from skyfleet.brain.schemes import scheme_stats
    from skyfleet.lacnet.env import LacnetEnv
    from skyfleet.lacnet.episode import run_episode

    scheme = _scheme(job.scheme, job.policy)
    env = LacnetEnv(job.scenario, seed=job.seed)
    try:
        out = run_episode(env, scheme, job.seed)
    except UsageError as err:  # a policy whose shape does not fit this point
        return _skipped(job, err)
    return _episode_row(job, out, flat_stats(scheme_stats(scheme)))


def metric_keys(rows: list[dict[str, Any]]) -> list[str]:
    """The measured numeric keys of `run --json` present in the rows, in their order."""
    seen: dict[str, None] = {}
    skip = {"value", "seed", "n_uav", "arrival_rate", "density_cycles_per_bit"}
    for r in rows:
        if r.get("status") != "ok":
            continue
        for k, v in r.items():
            if k in NOT_METRICS or k in skip or k.startswith("stats_"):
                continue
            if isinstance(v, bool) or not (isinstance(v, int | float) or v is None):
                continue
            seen.setdefault(k, None)
    return list(seen)


__all__ = [
    "ABLATION_SCHEMES",
    "PAPER_SEVERITY",
    "CONVERGENCE_SCHEMES",
    "DEFAULT_SCHEMES",
    "EXPERIMENTS",
    "FIRST_SEED",
    "QUICK",
    "Experiment",
    "Job",
    "Plan",
    "metric_keys",
    "plan_experiment",
    "run_job",
    "run_unit",
    "units",
    "train_scenario",
]
