"""``formation-env bench``: the policy comparison, NMPC, feedback, random and learned policies on the same episodes.

Every (policy, scenario, seed) episode starts from ``env.reset(seed=seed)``, so all policies see
the same initial conditions. Episodes run in parallel worker processes (one thread each), or on a
Ray cluster given its address. Results: one row per episode (``episodes.csv``), means with 95%
confidence intervals over seeds (``summary.csv``, ``summary.md``, ``summary.json``) and bar plots.
"""

from __future__ import annotations

import csv
import json
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from formation_env.rollout import SETTLE_TIME

MODELS = Path(__file__).resolve().parents[1] / "models"
BUILTIN = ("nmpc", "nmpc-ipopt", "feedback", "random")  # nmpc: solver="auto" (Gauss-Newton SQP at H = 3)
METRICS = ("return", "formation_error_rms", "formation_error_max", "cross_track_error_rms", "cross_track_error_max",
           "wheel_saturation", "success", "act_ms")  # fmt: skip


@dataclass
class BenchArgs:
    policies: list[str] = field(default_factory=list)  # default: BUILTIN + every folder in models/
    scenarios: list[str] = field(default_factory=lambda: ["paper-triangle", "circle-square"])
    seeds: int = 5
    duration: float = 30.0  # [s] per episode
    settle: float = SETTLE_TIME  # [s] errors are summarised after this time
    workers: int = 0  # processes; 0 = one per core
    ray_address: str | None = None  # run on this Ray cluster instead ("local" starts one here)
    out: Path = Path("runs/bench")
    quick: bool = False  # 2 seeds, 8 s episodes, the paper scenario only: about a minute

    def resolved(self) -> BenchArgs:
        a = BenchArgs(**asdict(self))
        if a.quick:
            a.seeds, a.duration, a.settle, a.scenarios = 2, 8.0, 4.0, ["paper-triangle"]
        if not a.policies:
            a.policies = [*BUILTIN, *shipped_models()]
        return a


def model_folder(name: str) -> Path | None:
    """The folder of a learned model: ``models/<name>`` or the path ``name``, if it holds model.zip."""
    folder = MODELS / name if (MODELS / name).is_dir() else Path(name)
    return folder if (folder / "model.zip").is_file() else None


def shipped_models() -> list[str]:
    return sorted(p.name for p in MODELS.iterdir() if (p / "model.zip").is_file()) if MODELS.is_dir() else []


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
        raise ValueError(f"policies: {name!r} is neither one of {BUILTIN} nor a model folder (with model.zip)")
    policy = LearnedPolicy.load(folder, env.possible_agents)
    space = policy.model.observation_space.shape[0]
    need = env.observation_space(env.possible_agents[0]).shape[0] * (len(env.possible_agents) if policy.central else 1)
    return policy if space == need else None


def run_task(policy_name: str, scenario: str, seed: int, duration: float, settle: float) -> dict[str, Any]:
    """One episode; returns its row (``skipped`` when a learned model does not fit the scenario)."""
    from formation_env import make_config, parallel_env
    from formation_env.rollout import run_episode

    dt = make_config(scenario).dt
    env = parallel_env(scenario=scenario, max_steps=max(int(round(duration / dt)), 1))
    row: dict[str, Any] = {"policy": policy_name, "scenario": scenario, "seed": seed}
    policy = make_policy(policy_name, env)
    if policy is None:
        return {**row, "skipped": True}
    ep = run_episode(env, policy, seed=seed)
    s = ep.summary(settle=settle)
    k = min(int(round(settle / env.config.dt)), len(ep.reward))
    success = (not s["terminated"]) and s["formation_error_max"] < 0.1 and s["cross_track_error_max"] < 0.1
    return {**row, "skipped": False, "steps": s["steps"], "return": s["return"],
            **{m: s[m] for m in METRICS[1:6]}, "success": float(success and k < len(ep.reward)),
            "act_ms": float(np.median(ep.act_seconds) * 1e3)}  # fmt: skip


def _init_worker() -> None:
    os.environ["OMP_NUM_THREADS"] = "1"
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass


def run_all(args: BenchArgs, progress: bool = True) -> list[dict[str, Any]]:
    tasks = [(p, sc, seed, args.duration, args.settle) for sc in args.scenarios for p in args.policies
             for seed in range(args.seeds)]  # fmt: skip
    rows: list[dict[str, Any]] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(tasks), desc="bench episodes", unit="ep")
    if args.ray_address:
        import ray

        ray.init(address=None if args.ray_address == "local" else args.ray_address, ignore_reinit_error=True,
                 include_dashboard=False, log_to_driver=False)  # fmt: skip
        remote = ray.remote(num_cpus=1)(run_task)
        pending = [remote.remote(*t) for t in tasks]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            rows.append(ray.get(done[0]))
            if bar is not None:
                bar.update(1)
    else:
        import multiprocessing as mp

        workers = args.workers or os.cpu_count() or 1
        ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker) as pool:
            for fut in as_completed([pool.submit(run_task, *t) for t in tasks]):
                rows.append(fut.result())
                if bar is not None:
                    bar.update(1)
    if bar is not None:
        bar.close()
    return sorted(rows, key=lambda r: (r["scenario"], r["policy"], r["seed"]))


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
    lines = [f"Episodes of {args.duration:g} s, {args.seeds} seeds, errors after {args.settle:g} s; mean ± 95% CI.", "",
             "| scenario | policy | return | formation RMS [m] | formation max [m] | cross-track RMS [m] | "
             "cross-track max [m] | wheel saturation | success | ms per action |",
             "|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for e in summary:
        cells = [f"{e[m]:.4g} ± {e[m + '_ci95']:.2g}" for m in METRICS]
        lines.append(f"| {e['scenario']} | {e['policy']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot(summary: list[dict[str, Any]], path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 3.6), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 3)
    labels = [f"{e['policy']}\n{e['scenario']}" for e in summary]
    for ax, (m, title, log) in zip(axes, [("formation_error_rms", "formation error RMS [m]", True),
                                           ("cross_track_error_rms", "cross-track error RMS [m]", True),
                                           ("act_ms", "compute per action [ms]", True)]):  # fmt: skip
        vals = [e[m] for e in summary]
        err = [0.0 if np.isnan(e[m + "_ci95"]) else e[m + "_ci95"] for e in summary]
        ax.bar(range(len(vals)), vals, yerr=err, capsize=3, color="tab:blue")
        ax.set_xticks(range(len(vals)), labels, fontsize=6, rotation=60)
        ax.set_title(title, fontsize=9)
        if log:
            ax.set_yscale("log")
    fig.savefig(path)
    return path


def bench(args: BenchArgs, progress: bool = True) -> list[dict[str, Any]]:
    """Run the benchmark and write its files; returns the summary."""
    args = args.resolved()
    for name in args.policies:  # fail before any work on a name that cannot be a policy
        if name not in BUILTIN and model_folder(name) is None:
            raise ValueError(f"policies: {name!r} is neither one of {BUILTIN} nor a model folder (with model.zip)")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = run_all(args, progress)
    summary = summarise(rows)
    with (out / "episodes.csv").open("w", newline="") as f:
        fields = ["policy", "scenario", "seed", "skipped", "steps", *METRICS]
        w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    with (out / "summary.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(summary[0]))
        w.writeheader()
        w.writerows(summary)
    table = markdown(summary, args)
    (out / "summary.md").write_text(table)
    (out / "summary.json").write_text(json.dumps({"args": {**asdict(args), "out": str(args.out)}, "summary": summary},
                                                 indent=2))  # fmt: skip
    plot(summary, out / "summary.png")
    print("\n" + table)
    print(f"wrote {out}/episodes.csv, summary.csv, summary.md, summary.json, summary.png")
    return summary
