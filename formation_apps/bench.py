"""``formation-env bench``: the policy comparison, NMPC, feedback, random and learned policies on the same episodes.

Every (policy, scenario, seed) episode starts from ``env.reset(seed=seed)``, so all policies see
the same initial conditions. Episodes run in parallel worker processes (one thread each), or on a
Ray cluster given its address. Results: one row per episode (``episodes.csv``), means with 95%
confidence intervals over seeds (``summary.csv``, ``summary.md``, ``summary.json``), and per policy
over all its episodes the table and figures of :mod:`formation_apps.bench_report` (``policies.csv``, first
in ``summary.md``; ``tradeoff.png``, ``families.png`` or ``scenarios.png``). The compute per
action is the mean wall time of ``act()`` (the median is in ``episodes.csv``).

Model folders are checked whole before any episode runs. Ctrl-C stops the run within about a
second (pending episodes cancelled, workers terminated); the episodes finished so far are
written, marked partial, and the ``KeyboardInterrupt`` is raised again. The output folder is
written whole (``formation_apps.records.output_folder``).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from formation_apps.bench_report import TABLE_FIELDS, group_table, policy_table, table_markdown, write_figures
from formation_apps.options import default_settle
from formation_apps.pool import run_pool, run_ray
from formation_apps.records import check_output_folder, output_folder, write_text
from formation_env.rollout import SETTLE_TIME
from formation_env.scenarios import SCENARIOS
from formation_env.splits import SUITES

MODELS = Path(__file__).resolve().parents[1] / "models"
BUILTIN = ("nmpc", "nmpc-ipopt", "feedback", "random")  # nmpc: solver="auto" (Gauss-Newton SQP at H = 3)
METRICS = (
    "return",
    "formation_error_rms",
    "formation_error_max",
    "cross_track_error_rms",
    "cross_track_error_max",
    "wheel_saturation",
    "success",
    "act_ms",
)


DEFAULTS = {"scenarios": ["paper-triangle", "circle-square"], "seeds": 5, "duration": 30.0, "settle": SETTLE_TIME}
QUICK = {"scenarios": ["paper-triangle"], "seeds": 2, "duration": 8.0, "settle": 4.0}


@dataclass
class BenchArgs:
    """Options of the benchmark; ``None`` takes the default (``QUICK``'s with ``quick``)."""

    policies: list[str] = field(default_factory=list)  # default: BUILTIN + every folder in models/
    scenarios: list[str] | None = None  # default: paper-triangle circle-square
    seeds: int | None = None  # episodes k = 0 .. seeds - 1 per policy and scenario; default 5
    duration: float | None = None  # [s] per episode; default 30
    settle: float | None = None  # [s] errors summarised after this; < duration; default SETTLE_TIME or duration / 2
    workers: int = 0  # processes; 0 = one per core, 1 = in this process
    ray_address: str | None = None  # run on this Ray cluster instead ("local" starts one here)
    out: Path = Path("runs/bench")
    quick: bool = False  # 2 seeds, 8 s episodes, the paper scenario only: about a minute
    suite: str | None = None  # a named suite (formation_env.splits.SUITES) instead of scenarios and seeds
    named: bool = True  # the policies were named (resolved() sets False when it fills in the default list)

    def resolved(self) -> BenchArgs:
        """Defaults filled in and every field checked (ValueError naming it)."""
        a = BenchArgs(**asdict(self))
        if a.suite is not None:  # one episode per scenario of the suite, seeded by the scenario
            from formation_apps.suite_bench import suite_scenarios

            if a.suite not in SUITES:
                raise ValueError(f"suite: expected one of {SUITES}, got {a.suite!r}")
            for name in ("scenarios", "seeds"):
                if getattr(a, name) is not None:
                    raise ValueError(f"{name}: not with suite (a suite fixes its scenarios and their seeds)")
            a.scenarios, a.seeds = [s.name for s in suite_scenarios(a.suite, a.quick)], 1
        defaults = QUICK if a.quick else DEFAULTS
        if a.settle is None and a.duration is not None:  # the default, or half of a shorter episode
            a.settle = default_settle(a.duration, defaults["settle"])
        for key, value in defaults.items():
            if getattr(a, key) is None:
                setattr(a, key, list(value) if isinstance(value, list) else value)
        if not a.policies:
            a.policies, a.named = [*BUILTIN, *shipped_models()], False
        if isinstance(a.seeds, bool) or not isinstance(a.seeds, (int, np.integer)) or a.seeds < 1:
            raise ValueError(f"seeds: expected a positive integer, got {a.seeds!r}")
        if isinstance(a.workers, bool) or not isinstance(a.workers, (int, np.integer)) or a.workers < 0:
            raise ValueError(f"workers: expected an integer >= 0, got {a.workers!r}")
        for name in ("duration", "settle"):
            v = getattr(a, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.number)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"{name}: expected a finite number of seconds >= 0, got {v!r}")
        if not a.duration > 0:
            raise ValueError(f"duration: expected a positive number of seconds, got {a.duration!r}")
        if not a.settle < a.duration:
            raise ValueError(f"settle: expected less than duration = {a.duration:g} s, got {a.settle:g}")
        for sc in a.scenarios if a.suite is None else ():
            if sc not in SCENARIOS:
                raise ValueError(f"scenarios: {sc!r} is not one of {sorted(SCENARIOS)}")
        return a


NOT_A_POLICY = "is neither one of {builtin} nor a model folder (with model.zip, or BenchMARL's actor_n<N>.npz)"


def is_model_folder(folder: Path) -> bool:
    """Whether ``folder`` holds a learned model: SB3's model.zip, or BenchMARL's actors (unchecked)."""
    from baselines.benchmarl_policy import is_benchmarl_folder

    return (folder / "model.zip").is_file() or is_benchmarl_folder(folder)


def model_folder(name: str) -> Path | None:
    """The folder of a learned model: ``models/<name>`` or the path ``name``, if it holds one (``is_model_folder``)."""
    folder = MODELS / name if (MODELS / name).is_dir() else Path(name)
    return folder if is_model_folder(folder) else None


def shipped_models() -> list[str]:
    return sorted(p.name for p in MODELS.iterdir() if is_model_folder(p)) if MODELS.is_dir() else []


def fitting_models(scenario: str) -> list[str]:
    """The shipped models whose observation fits the named scenario (the suite's fit none of the presets)."""
    from baselines.policies import LearnedPolicy
    from formation_env import parallel_env

    env = parallel_env(scenario=scenario)
    return [name for name in shipped_models() if LearnedPolicy.load(MODELS / name, env.possible_agents).fits(env)]


class RandomPolicy:
    """Uniform random actions (seeded by ``reset``)."""

    def __init__(self, agents: list[str]):
        self.agents, self.rng = agents, np.random.default_rng()

    def reset(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)

    def act(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {a: self.rng.uniform(-1, 1, 4).astype(np.float32) for a in observations}


def make_policy(name: str, env: Any) -> Any | None:
    """The policy called ``name`` for ``env``, or None if a learned model does not fit the env."""
    from controllers import DistributedNMPC, FeedbackPolicy

    if name == "nmpc":
        return DistributedNMPC(env)
    if name == "nmpc-ipopt":
        return DistributedNMPC(env, solver="ipopt")
    if name == "feedback":
        return FeedbackPolicy(env)
    if name == "random":
        return RandomPolicy(env.possible_agents)
    from baselines.policies import LearnedPolicy

    folder = model_folder(name)
    if folder is None:
        raise ValueError(f"policies: {name!r} " + NOT_A_POLICY.format(builtin=BUILTIN))
    policy = LearnedPolicy.load(folder, env.possible_agents)
    return policy.for_env(env) if policy.fits(env) else None


def check_policies(args: BenchArgs) -> None:
    """Before any episode: every name is a policy, every model folder loads whole and fits a scenario.

    A model that fits some of the scenarios (``LearnedPolicy.for_env``: a shared model reads
    observations with up to its own number of neighbour slots) is skipped on the others; a shipped
    model of the default list that fits none (one trained for other scenarios) is skipped on all.

    Raises:
        ValueError: naming the policy or the file and what is wrong.
    """
    from baselines.policies import LearnedPolicy
    from formation_env import parallel_env

    envs = None
    for name in args.policies:
        if name in BUILTIN:
            continue
        folder = model_folder(name)
        if folder is None:
            raise ValueError(f"policies: {name!r} " + NOT_A_POLICY.format(builtin=BUILTIN))
        if args.suite is not None:  # a model that fits none of the suite's scenarios is skipped on all of them
            LearnedPolicy.load(folder, parallel_env().possible_agents)
            continue
        envs = envs or {sc: parallel_env(scenario=sc) for sc in args.scenarios}
        policy = LearnedPolicy.load(folder, envs[args.scenarios[0]].possible_agents)
        if args.named and not any(policy.fits(env) for env in envs.values()):
            first = args.scenarios[0]
            try:
                policy.for_env(envs[first])
            except ValueError as exc:
                raise ValueError(
                    f"policies: the model fits none of the scenarios {', '.join(args.scenarios)} ({first}: {exc})"
                ) from None


def run_task(
    policy_name: str, scenario: str | dict[str, Any], seed: int, duration: float, settle: float
) -> dict[str, Any]:
    """One episode of a named preset or of a suite's scenario (its dict); returns its row (``skipped`` when a
    learned model does not fit the scenario)."""
    from formation_env import Scenario, make_config, parallel_env
    from formation_env.rollout import run_episode, succeeded

    if isinstance(scenario, dict):
        sc = Scenario.from_dict(scenario)
        env = sc.make_env(max_steps=max(int(round(duration / sc.config().dt)), 1))
        row: dict[str, Any] = {"policy": policy_name, "scenario": sc.name, "family": sc.family, "seed": seed}
    else:
        dt = make_config(scenario).dt
        env = parallel_env(scenario=scenario, max_steps=max(int(round(duration / dt)), 1))
        row = {"policy": policy_name, "scenario": scenario, "seed": seed}
    policy = make_policy(policy_name, env)
    if policy is None:
        return {**row, "skipped": True}
    ep = run_episode(env, policy, seed=seed)
    s = ep.summary(settle=settle)
    success = succeeded(s)
    return {
        **row,
        "skipped": False,
        "steps": s["steps"],
        "return": s["return"],
        **{m: s[m] for m in METRICS[1:6]},
        "success": float(success),
        "act_ms": float(np.mean(ep.act_seconds) * 1e3),
        "act_ms_median": float(np.median(ep.act_seconds) * 1e3),
    }


def tasks_of(args: BenchArgs) -> list[tuple[str, str | dict[str, Any], int, float, float]]:
    if args.suite is not None:
        from formation_apps.suite_bench import suite_scenarios

        scenarios = suite_scenarios(args.suite, args.quick)
        return [(p, s.to_dict(), s.seed, args.duration, args.settle) for s in scenarios for p in args.policies]
    return [
        (p, sc, seed, args.duration, args.settle)
        for sc in args.scenarios
        for p in args.policies
        for seed in range(args.seeds)
    ]


def run_all(args: BenchArgs, progress: bool = True) -> tuple[list[dict[str, Any]], BaseException | None]:
    """Run every episode; returns the rows finished and what stopped the run early (None if nothing did).

    On Ctrl-C or a failing episode, pending episodes are cancelled and the workers stopped at once.
    """
    tasks = tasks_of(args)
    rows: list[dict[str, Any]] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(tasks), desc="bench episodes", unit="ep")

    def done(row: dict[str, Any]) -> None:
        rows.append(row)
        if bar is not None:
            bar.update(1)

    stopped = None
    try:
        if args.ray_address:
            run_ray(tasks, args.ray_address, done, task=run_task)
        elif (
            args.workers == 1
        ):  # in this process, with one BLAS thread as a worker has (formation_apps.pool.init_worker)
            from threadpoolctl import threadpool_limits

            with threadpool_limits(1):
                for t in tasks:
                    done(run_task(*t))
        else:
            run_pool(tasks, args.workers or os.cpu_count() or 1, done, task=run_task)
    except BaseException as exc:  # Ctrl-C or an episode's error: keep what finished
        stopped = exc
    finally:
        if bar is not None:
            bar.close()
    return sorted(rows, key=lambda r: (r["scenario"], r["policy"], r["seed"])), stopped


def summarise(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Mean and 95% confidence half-width (Student t) over seeds, per policy and scenario."""
    from scipy import stats

    out = []
    keys = sorted({(r["scenario"], r["policy"]) for r in rows}, key=lambda k: (k[0], k[1]))
    for scenario, policy in keys:
        group = [r for r in rows if r["scenario"] == scenario and r["policy"] == policy and not r["skipped"]]
        if not group:
            continue
        entry: dict[str, Any] = {"scenario": scenario, "policy": policy, "episodes": len(group)}
        for m in METRICS:
            v = np.array([r[m] for r in group], dtype=float)
            half = (
                float(stats.t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / np.sqrt(len(v))) if len(v) > 1 else float("nan")
            )
            entry[m], entry[m + "_ci95"] = float(v.mean()), half
        out.append(entry)
    return out


def markdown(summary: list[dict[str, Any]], args: BenchArgs) -> str:
    lines = [
        f"Episodes of {args.duration:g} s, {args.seeds} seeds, errors after {args.settle:g} s; mean ± 95% CI.",
        "",
        "| scenario | policy | return | formation RMS [m] | formation max [m] | cross-track RMS [m] | "
        "cross-track max [m] | wheel saturation | success | mean ms per action |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for e in summary:
        cells = [f"{e[m]:.4g} ± {e[m + '_ci95']:.2g}" for m in METRICS]
        lines.append(f"| {e['scenario']} | {e['policy']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def bench(args: BenchArgs, progress: bool = True) -> list[dict[str, Any]]:
    """Run the benchmark and write its files; returns the summary.

    Raises:
        ValueError: a bad option or model folder, before any episode runs.
        KeyboardInterrupt: after writing the episodes finished so far, marked partial.
    """
    args = args.resolved()
    check_output_folder(args.out)
    check_policies(args)  # fail before any work on a name that cannot be a policy or a broken model folder
    rows, stopped = run_all(args, progress)
    summary = summarise(rows)
    planned = len(tasks_of(args))
    status = {"partial": stopped is not None, "episodes_done": len(rows), "episodes_planned": planned}
    if stopped is not None:
        why = (
            "interrupted (Ctrl-C)" if isinstance(stopped, KeyboardInterrupt) else f"{type(stopped).__name__}: {stopped}"
        )
        status["stopped_by"] = why
    group_key = "family" if args.suite is not None else "scenario"
    policies, groups = policy_table(rows), group_table(rows, group_key)
    if args.suite is not None:
        what = f"the scenarios of suite {args.suite!r} (one episode of {args.duration:g} s each)"
    else:
        what = f"{', '.join(args.scenarios)} x seeds 0-{args.seeds - 1} ({args.duration:g} s episodes)"
    table = markdown(summary, args)
    families = None
    if args.suite is not None:  # per family, over scenarios
        from formation_apps.suite_bench import family_markdown, family_summary

        families = family_summary(rows, METRICS)
        table = family_markdown(families, args.suite, args.duration, args.settle) + "\n" + table
    table = table_markdown(policies, what) + "\n" + table  # the table a reader wants first
    if status["partial"]:
        table = f"**Partial**: {status['stopped_by']} after {len(rows)} of {planned} episodes.\n\n" + table
    out = Path(args.out)
    with output_folder(out) as staging:
        fields = ["policy", "scenario", *(["family"] if families is not None else []), "seed", "skipped", "steps"]
        fields += [*METRICS, "act_ms_median"]
        write_text(_csv(rows, fields), staging / "episodes.csv")
        write_text(
            _csv(summary, ["scenario", "policy", "episodes", *(k for m in METRICS for k in (m, m + "_ci95"))]),
            staging / "summary.csv",
        )
        write_text(table, staging / "summary.md")
        record = {**status, "args": {**asdict(args), "out": str(args.out)}, "policies": policies, "summary": summary}
        record["groups"] = groups
        if families is not None:
            record["families"] = families
        write_text(json.dumps(record, indent=2), staging / "summary.json")
        names = ["episodes.csv", "summary.csv", "summary.md", "summary.json"]
        if families is not None:
            keys = ["family", "policy", "scenarios", "skipped", *(k for m in METRICS for k in (m, m + "_ci95"))]
            write_text(_csv(families, keys), staging / "families.csv")
            names.append("families.csv")
        write_text(_csv(policies, list(TABLE_FIELDS)), staging / "policies.csv")
        names.append("policies.csv")
        if policies:
            title = f"suite {args.suite!r}" if args.suite is not None else ", ".join(args.scenarios)
            names += write_figures(policies, groups, group_key, staging, title)
    print("\n" + table)
    print(f"wrote {out}/" + ", ".join(names))
    if isinstance(stopped, BaseException):
        raise stopped
    return summary


def _csv(rows: list[dict[str, Any]], fields: list[str]) -> str:
    f = io.StringIO()
    w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
    w.writeheader()
    w.writerows(rows)
    return f.getvalue()
