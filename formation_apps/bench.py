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

from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from formation_apps.arguments import (
    NONNEG,
    NONNEG_INT,
    OUT_HELP,
    POSITIVE,
    POSITIVE_INT,
    RAY_HELP,
    SETTLE_HELP,
    WORKERS_HELP,
    EpisodeArgs,
    FieldError,
    arg,
    check_output,
    default_settle,
)
from formation_apps.bench_report import TABLE_FIELDS, group_table, policy_table, table_markdown, write_figures
from formation_apps.grid import Outcome, run_grid, write_results
from formation_apps.records import csv_text, json_text
from formation_apps.suite_bench import family_markdown, family_summary, suite_scenarios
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


@dataclass(frozen=True)
class BenchArgs(EpisodeArgs):
    """``formation-env bench``: NMPC, feedback, random and learned policies on the same episodes.

    ``None`` takes the default (``QUICK``'s with ``quick``): :meth:`resolved` fills it in.
    """

    policies: list[str] = arg(
        [], "nmpc, feedback, random and/or model folders (default: all, with every model in models/)"
    )
    scenarios: list[str] | None = arg(None, "default: paper-triangle circle-square", choices=sorted(SCENARIOS))
    seeds: int | None = arg(None, "episodes per policy and scenario: seeds 0..SEEDS-1 (default: 5)", check=POSITIVE_INT)
    suite: str | None = arg(
        None,
        "run every scenario of this suite of formation_env.splits instead (one episode each, its own seed; "
        "with --quick the first scenario of each family); adds a summary per family",
        choices=SUITES,
    )
    duration: float | None = arg(None, "[s] per episode (default: 30)", check=POSITIVE)
    settle: float | None = arg(None, SETTLE_HELP, check=NONNEG)  # < duration
    workers: int = arg(0, WORKERS_HELP, check=NONNEG_INT)
    ray_address: str | None = arg(None, RAY_HELP)
    out: Path = arg(Path("runs/bench"), OUT_HELP)
    quick: bool = arg(False, "defaults of 2 seeds, 8 s episodes (settle 4 s), paper scenario: about a minute")
    named: bool = arg(True, cli=False)  # the policies were named (resolved() sets False when it fills in all)

    def resolved(self) -> BenchArgs:
        """Defaults filled in and checked (FieldError naming the field); a suite's scenarios are its own (tasks_of)."""
        new: dict[str, Any] = {}
        if self.suite is not None:  # one episode per scenario of the suite (tasks_of), seeded by the scenario
            if self.scenarios is not None or self.seeds not in (None, 1):
                name = "scenarios" if self.scenarios is not None else "seeds"
                raise FieldError(name, "not with --suite (a suite fixes its scenarios and their seeds)")
            new["seeds"] = 1
        defaults = QUICK if self.quick else DEFAULTS
        if self.settle is None and self.duration is not None:  # the default, or half of a shorter episode
            new["settle"] = default_settle(self.duration, defaults["settle"])
        for key, value in defaults.items():
            if getattr(self, key) is None and not (key == "scenarios" and self.suite is not None):
                new.setdefault(key, list(value) if isinstance(value, list) else value)
        if not self.policies:
            new |= {"policies": [*BUILTIN, *shipped_models()], "named": False}
        return replace(self, **new)

    def check(self) -> None:
        """Of the resolved arguments: the output folder can be written, every policy is one (:func:`check_policies`)."""
        check_output(self.out)
        check_policies(self)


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
        raise FieldError("policies", f"{name!r} " + NOT_A_POLICY.format(builtin=BUILTIN))
    policy = LearnedPolicy.load(folder, env.possible_agents)
    return policy.for_env(env) if policy.fits(env) else None


def check_policies(args: BenchArgs) -> None:
    """Before any episode: every name is a policy, every model folder loads whole and fits a scenario.

    A model that fits some of the scenarios (``LearnedPolicy.for_env``: a shared model reads
    observations with up to its own number of neighbour slots) is skipped on the others; a shipped
    model of the default list that fits none (one trained for other scenarios) is skipped on all.

    Raises:
        FieldError: of ``policies``, naming the policy or the file and what is wrong.
    """
    from baselines.policies import LearnedPolicy
    from formation_env import parallel_env

    envs = None
    for name in args.policies:
        if name in BUILTIN:
            continue
        folder = model_folder(name)
        if folder is None:
            raise FieldError("policies", f"{name!r} " + NOT_A_POLICY.format(builtin=BUILTIN))
        try:
            if args.suite is not None:  # a model that fits none of the suite's scenarios is skipped on all of them
                LearnedPolicy.load(folder, parallel_env().possible_agents)
                continue
            envs = envs or {sc: parallel_env(scenario=sc) for sc in args.scenarios}
            policy = LearnedPolicy.load(folder, envs[args.scenarios[0]].possible_agents)
        except ValueError as exc:  # a file of the folder, named
            raise FieldError("policies", str(exc)) from None
        if args.named and not any(policy.fits(env) for env in envs.values()):
            first = args.scenarios[0]
            try:
                policy.for_env(envs[first])
            except ValueError as exc:
                raise FieldError(
                    "policies", f"the model fits none of the scenarios {', '.join(args.scenarios)} ({first}: {exc})"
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
        scenarios = suite_scenarios(args.suite, args.quick)
        return [(p, s.to_dict(), s.seed, args.duration, args.settle) for s in scenarios for p in args.policies]
    return [
        (p, sc, seed, args.duration, args.settle)
        for sc in args.scenarios
        for p in args.policies
        for seed in range(args.seeds)
    ]


def run_all(args: BenchArgs, progress: bool = True) -> Outcome:
    """Every episode (:func:`formation_apps.grid.run_grid`), rows sorted by scenario, policy and seed."""
    outcome = run_grid(
        tasks_of(args),
        run_task,
        workers=args.workers,
        ray_address=args.ray_address,
        desc="bench episodes",
        unit="ep",
        progress=progress,
    )
    outcome.rows.sort(key=lambda r: (r["scenario"], r["policy"], r["seed"]))
    return outcome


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
    args.check()  # fail before any work on a name that cannot be a policy or a broken model folder
    outcome = run_all(args, progress)
    rows = outcome.rows
    summary = summarise(rows)
    group_key = "family" if args.suite is not None else "scenario"
    policies, groups = policy_table(rows), group_table(rows, group_key)
    if args.suite is not None:
        what = f"the scenarios of suite {args.suite!r} (one episode of {args.duration:g} s each)"
    else:
        what = f"{', '.join(args.scenarios)} x seeds 0-{args.seeds - 1} ({args.duration:g} s episodes)"
    table = markdown(summary, args)
    families = None
    if args.suite is not None:  # per family, over scenarios
        families = family_summary(rows, METRICS)
        table = family_markdown(families, args.suite, args.duration, args.settle) + "\n" + table
    table = outcome.note() + table_markdown(policies, what) + "\n" + table  # the table a reader wants first
    fields = ["policy", "scenario", *(["family"] if families is not None else []), "seed", "skipped", "steps"]
    scenarios = args.scenarios if args.suite is None else [s.name for s in suite_scenarios(args.suite, args.quick)]
    record = {**outcome.status(), "args": {**asdict(args), "scenarios": scenarios, "out": str(args.out)}}
    record["policies"] = policies
    record |= {"summary": summary, "groups": groups, **({"families": families} if families is not None else {})}
    files = {
        "episodes.csv": csv_text(rows, [*fields, *METRICS, "act_ms_median"]),
        "summary.csv": csv_text(
            summary, ["scenario", "policy", "episodes", *(k for m in METRICS for k in (m, m + "_ci95"))]
        ),
        "summary.md": table,
        "summary.json": json_text(record),
    }
    if families is not None:
        keys = ["family", "policy", "scenarios", "skipped", *(k for m in METRICS for k in (m, m + "_ci95"))]
        files["families.csv"] = csv_text(families, keys)
    files["policies.csv"] = csv_text(policies, list(TABLE_FIELDS))
    title = f"suite {args.suite!r}" if args.suite is not None else ", ".join(args.scenarios)

    def figures(folder: Path) -> list[str]:
        return write_figures(policies, groups, group_key, folder, title) if policies else []

    names = write_results(args.out, files, figures=figures)
    outcome.finish(table, f"{args.out}/" + ", ".join(names))
    return summary
