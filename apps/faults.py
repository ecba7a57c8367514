"""``formation-env faults``: the NMPC and the learned policies under communication, timing and sensing faults.

Every fault is a *case* run over the same seeds as the fault-free run of the same policy; its
score is the ratio of the formation RMS after ``settle`` seconds to the fault-free run of the
same seed, averaged over seeds (per-seed ratios are kept too). The sweep:

- NMPC communication (:class:`~controllers.nmpc.network.Network`): message loss 0 to 0.5 x delay 0
  to 5 updates (the heat map), bursts of loss, a switching topology.
- NMPC timing (:class:`~controllers.nmpc.faults.UpdateSchedule`): clock jitter up to half a period
  (with and without the latency compensation), skipped updates, robots on their own periods.
- The env's faults (:mod:`formation_env.core.faults`), for every policy alike: pose noise, a
  delay on the neighbour part of the observation, computation latency.

Learned policies exchange no messages (each acts on its own observation), so the network and
schedule faults do not apply to them: the table marks those rows ``n/a``. Episodes run in worker
processes (one thread each). Files, each written atomically: ``episodes.csv``, ``summary.csv``,
``summary.md``, ``summary.json`` (with the fault targets, met or not), ``loss_delay.png``
and ``env_faults.png``.
"""

from __future__ import annotations

import csv
import io
import os
import tempfile
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from apps.records import write_json, write_text
from formation_env.rollout import SETTLE_TIME

LOSSES = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5)
DELAYS = (0, 1, 2, 3, 4, 5)
# NMPC-only cases beyond the loss x delay grid: (family, label, network kwargs, schedule kwargs)
NMPC_CASES = (
    ("asynchrony", "jitter 0.25", {}, {"jitter": 0.25}),
    ("asynchrony", "jitter 0.5", {}, {"jitter": 0.5}),
    ("asynchrony", "jitter 0.5 uncompensated", {}, {"jitter": 0.5, "compensate": False}),
    ("asynchrony", "skip 0.3", {}, {"skip": 0.3}),
    ("asynchrony", "periods 1,2,3", {}, {"update_every": (1, 2, 3)}),
    ("bursts", "bursts 0.3 x 5", {"burst_loss": 0.3, "burst_length": 5.0}, {}),
    ("topology", "edge down 0.3", {"edge_down": 0.3}, {}),
)
ENV_CASES = (  # (label, env faults), for every policy
    ("pose noise 0.01 m", {"pose_noise": 0.01}),
    ("pose noise 0.03 m", {"pose_noise": 0.03}),
    ("neighbour delay 2", {"neighbour_delay": 2}),
    ("neighbour delay 5", {"neighbour_delay": 5}),
    ("latency 0.5", {"latency": 0.5}),
    ("latency 1", {"latency": 1.0}),
)
# the fault targets: (label, case, largest ratio to the fault-free run)
TARGETS = (
    ("50% loss, 5-update delay", "loss 0.5 delay 5", 2.0),
    ("30% loss, 2-update delay", "loss 0.3 delay 2", 1.25),
    ("jitter up to half a period", "jitter 0.5", 1.5),
)


@dataclass
class FaultArgs:
    policies: list[str] = field(default_factory=list)  # default: nmpc + every model in models/
    seeds: int = 3  # seeds 1..seeds
    duration: float = 30.0  # [s] per episode
    settle: float = SETTLE_TIME  # [s] the formation RMS is taken after this time
    scenario: str = "paper-triangle"
    workers: int = 0  # processes; 0 = one per core
    out: Path = Path("runs/faults")
    quick: bool = False  # 1 seed, 6 s episodes, loss {0, 0.5} x delay {0, 5}, a few other cases

    def resolved(self) -> FaultArgs:
        from apps.compare import shipped_models

        a = FaultArgs(**asdict(self))
        if not (isinstance(a.seeds, int) and 1 <= a.seeds <= 1000):
            raise ValueError(f"--seeds: expected a number of seeds from 1 to 1000, got {a.seeds!r}")
        if not (np.isfinite(a.duration) and 0 < a.duration <= 3600):
            raise ValueError(f"--duration: expected seconds in (0, 3600], got {a.duration!r}")
        if not (np.isfinite(a.settle) and 0 <= a.settle < a.duration):
            raise ValueError(f"--settle: expected seconds in [0, duration), got {a.settle!r}")
        if a.quick:
            a.seeds, a.duration, a.settle = 1, 6.0, 3.0
        if not a.policies:
            a.policies = ["nmpc", *shipped_models()]
        return a


def cases(args: FaultArgs) -> list[dict[str, Any]]:
    """Every (policy, fault) case: ``family``, ``label``, ``network``, ``schedule``, ``env`` kwargs."""
    out = []
    grid = [
        (loss, delay)
        for loss in (LOSSES if not args.quick else (0.0, 0.5))
        for delay in (DELAYS if not args.quick else (0, 5))
    ]
    for policy in args.policies:
        out.append(dict(policy=policy, family="none", label="fault-free", network={}, schedule={}, env={}))
        if policy == "nmpc":
            for loss, delay in grid:
                if loss or delay:
                    out.append(
                        dict(
                            policy=policy,
                            family="loss x delay",
                            label=f"loss {loss:g} delay {delay}",
                            network={"loss": loss, "delay": delay},
                            schedule={},
                            env={},
                        )
                    )
            extra = NMPC_CASES if not args.quick else NMPC_CASES[1:2]
            out += [dict(policy=policy, family=f, label=lab, network=n, schedule=s, env={}) for f, lab, n, s in extra]
        envs = ENV_CASES if not args.quick else ENV_CASES[::3]
        out += [dict(policy=policy, family="env", label=lab, network={}, schedule={}, env=e) for lab, e in envs]
    return out


def run_case(case: dict[str, Any], seed: int, scenario: str, duration: float, settle: float) -> dict[str, Any]:
    """One episode of one case; its row (``skipped`` when a learned model does not fit the scenario)."""
    from formation_env import make_config, parallel_env
    from formation_env.rollout import run_episode

    dt = make_config(scenario).dt
    env = parallel_env(scenario=scenario, max_steps=max(int(round(duration / dt)), 1), faults=case["env"] or None)
    row: dict[str, Any] = {"policy": case["policy"], "family": case["family"], "fault": case["label"], "seed": seed}
    if case["policy"] == "nmpc":
        from controllers.nmpc import DistributedNMPC, Network
        from controllers.nmpc.faults import UpdateSchedule

        policy: Any = DistributedNMPC(
            env,
            network=Network(env.config.graph.neighbours, **case["network"]),
            schedule=UpdateSchedule(**case["schedule"]),
        )
    else:
        from apps.compare import make_policy

        policy = make_policy(case["policy"], env)
        if policy is None:
            return {**row, "skipped": True}
    ep = run_episode(env, policy, seed=seed)
    s = ep.summary(settle=settle)
    row |= {
        "skipped": False,
        "steps": s["steps"],
        "formation_rms": s["formation_error_rms"],
        "cross_track_rms": s["cross_track_error_rms"],
    }
    if case["policy"] == "nmpc":
        row |= {k: v for k, v in policy.fault_stats.items() if not k.startswith("worker_")}
    return row


def _init_worker() -> None:
    os.environ["OMP_NUM_THREADS"] = "1"
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass


def run_all(args: FaultArgs, progress: bool = True) -> list[dict[str, Any]]:
    import multiprocessing as mp

    from tqdm import tqdm

    tasks = [
        (c, seed, args.scenario, args.duration, args.settle) for c in cases(args) for seed in range(1, args.seeds + 1)
    ]
    rows = []
    ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
    with (
        tqdm(total=len(tasks), desc="fault episodes", unit="ep", disable=not progress) as bar,
        ProcessPoolExecutor(
            max_workers=args.workers or os.cpu_count() or 1, mp_context=ctx, initializer=_init_worker
        ) as pool,
    ):
        for fut in as_completed([pool.submit(run_case, *t) for t in tasks]):
            rows.append(fut.result())
            bar.update(1)
    order = ["none", "loss x delay", "bursts", "topology", "asynchrony", "env"]
    return sorted(
        rows, key=lambda r: (r["policy"] != "nmpc", r["policy"], order.index(r["family"]), r["fault"], r["seed"])
    )


def summarise(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (policy, fault): mean formation RMS and the mean of its per-seed ratios to the fault-free run."""
    base = {(r["policy"], r["seed"]): r["formation_rms"] for r in rows if r["family"] == "none" and not r["skipped"]}
    out, keys = [], []
    for r in rows:
        if (r["policy"], r["family"], r["fault"]) not in keys:
            keys.append((r["policy"], r["family"], r["fault"]))
    for policy, family, fault in keys:
        group = [
            r
            for r in rows
            if (r["policy"], r["family"], r["fault"]) == (policy, family, fault)
            and not r["skipped"]
            and (policy, r["seed"]) in base
        ]
        if not group:
            continue
        ratios = [r["formation_rms"] / base[(policy, r["seed"])] for r in group]
        entry = {
            "policy": policy,
            "family": family,
            "fault": fault,
            "episodes": len(group),
            "formation_rms": float(np.mean([r["formation_rms"] for r in group])),
            "ratio": float(np.mean(ratios)),
            "ratio_min": float(np.min(ratios)),
            "ratio_max": float(np.max(ratios)),
        }
        for k in ("network_dropped", "network_stale_uses", "failures", "skipped", "idle"):
            if k in group[0]:
                entry[k] = float(np.mean([r[k] for r in group]))
        out.append(entry)
    return out


def targets(summary: list[dict[str, Any]]) -> list[dict[str, Any]]:
    by_fault = {e["fault"]: e for e in summary if e["policy"] == "nmpc"}
    out = []
    for label, fault, limit in TARGETS:
        e = by_fault.get(fault)
        ratio = e["ratio"] if e else float("nan")
        out.append(
            {
                "target": label,
                "case": fault,
                "limit": limit,
                "ratio": ratio,
                "met": bool(e is not None and ratio <= limit),
            }
        )
    return out


def markdown(summary: list[dict[str, Any]], goals: list[dict[str, Any]], args: FaultArgs) -> str:
    lines = [
        f"Formation RMS after {args.settle:g} s of {args.duration:g} s episodes ({args.scenario}), seeds 1-"
        f"{args.seeds}; ratio = mean over seeds of RMS / fault-free RMS of the same seed (min-max).",
        "",
        "| policy | family | fault | formation RMS [mm] | ratio | range |",
        "|---|---|---|---|---|---|",
    ]
    families = [e["family"] for e in summary if e["policy"] == "nmpc"]
    for e in summary:
        lines.append(
            f"| {e['policy']} | {e['family']} | {e['fault']} | {1e3 * e['formation_rms']:.2f} | "
            f"{e['ratio']:.2f}x | {e['ratio_min']:.2f}-{e['ratio_max']:.2f} |"
        )
    learned = sorted({e["policy"] for e in summary} - {"nmpc"})
    if learned and families:
        na = sorted(set(families) - {"none", "env"})
        lines += [
            "",
            f"Learned policies ({', '.join(learned)}) send no messages and have no update schedule: "
            f"the {', '.join(na)} faults are n/a for them; only the env faults apply.",
        ]
    lines += ["", "| target (NMPC) | limit | measured | met |", "|---|---|---|---|"]
    lines += [
        f"| {g['target']} | {g['limit']:g}x | "
        + (f"{g['ratio']:.2f}x | {'yes' if g['met'] else 'NO'} |" if np.isfinite(g["ratio"]) else "not run | - |")
        for g in goals
    ]
    return "\n".join(lines) + "\n"


def _save(fig: Any, path: Path) -> Path:
    """Save a figure atomically (a temporary sibling, then moved into place)."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".png")
    os.close(fd)
    try:
        fig.savefig(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def plot(summary: list[dict[str, Any]], out: Path) -> list[Path]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    paths = []
    grid = {
        e["fault"]: e["ratio"] for e in summary if e["policy"] == "nmpc" and e["family"] in ("loss x delay", "none")
    }
    losses = sorted({float(f.split()[1]) for f in grid if f.startswith("loss")} | {0.0})
    delays = sorted({int(f.split()[3]) for f in grid if f.startswith("loss")} | {0})
    if len(grid) > 1:
        m = np.array(
            [
                [
                    grid.get(f"loss {lo:g} delay {d}", grid.get("fault-free") if not (lo or d) else np.nan)
                    for d in delays
                ]
                for lo in losses
            ],
            dtype=float,
        )
        fig = Figure(figsize=(5.2, 4.2), dpi=110, layout="constrained")
        FigureCanvasAgg(fig)
        ax = fig.subplots()
        im = ax.imshow(m, origin="lower", cmap="viridis", aspect="auto")
        ax.set_xticks(range(len(delays)), [str(d) for d in delays])
        ax.set_yticks(range(len(losses)), [f"{lo:g}" for lo in losses])
        ax.set_xlabel("delay [updates]")
        ax.set_ylabel("message loss probability")
        ax.set_title("NMPC: formation RMS / fault-free", fontsize=9)
        for (i, j), v in np.ndenumerate(m):
            ax.text(j, i, f"{v:.2f}", ha="center", va="center", fontsize=7, color="w")
        fig.colorbar(im, ax=ax)
        paths.append(_save(fig, out / "loss_delay.png"))
    env = [e for e in summary if e["family"] == "env"]
    if env:
        faults = list(dict.fromkeys(e["fault"] for e in env))
        policies = list(dict.fromkeys(e["policy"] for e in env))
        fig = Figure(figsize=(max(6.0, 1.3 * len(faults)), 3.8), dpi=110, layout="constrained")
        FigureCanvasAgg(fig)
        ax = fig.subplots()
        width = 0.8 / len(policies)
        for k, p in enumerate(policies):
            vals = {e["fault"]: e["ratio"] for e in env if e["policy"] == p}
            ax.bar(np.arange(len(faults)) + k * width, [vals.get(f, np.nan) for f in faults], width, label=p)
        ax.axhline(1.0, color="k", lw=0.8)
        ax.set_xticks(np.arange(len(faults)) + 0.4 - width / 2, faults, fontsize=7, rotation=20)
        ax.set_yscale("log")
        ax.set_ylabel("formation RMS / fault-free")
        ax.set_title("env faults, every policy", fontsize=9)
        ax.legend(fontsize=6)
        paths.append(_save(fig, out / "env_faults.png"))
    return paths


def _csv(rows: list[dict[str, Any]]) -> str:
    fields = list(dict.fromkeys(k for r in rows for k in r))
    f = io.StringIO()
    w = csv.DictWriter(f, fieldnames=fields, restval="")
    w.writeheader()
    w.writerows(rows)
    return f.getvalue()


def run_faults(args: FaultArgs, progress: bool = True) -> dict[str, Any]:
    """Run the sweep and write its files; returns the summary and the targets."""
    from apps.compare import model_folder

    args = args.resolved()
    for name in args.policies:  # fail before any work on a name that cannot be a policy
        if name != "nmpc" and model_folder(name) is None:
            raise ValueError(f"--policies: {name!r} is neither nmpc nor a model folder (with model.zip)")
    out = Path(args.out)
    rows = run_all(args, progress)
    summary = summarise(rows)
    goals = targets(summary)
    table = markdown(summary, goals, args)
    write_text(_csv(rows), out / "episodes.csv")
    write_text(_csv(summary), out / "summary.csv")
    write_text(table, out / "summary.md")
    write_json(
        {"args": {**asdict(args), "out": str(args.out)}, "summary": summary, "targets": goals}, out / "summary.json"
    )
    figures = plot(summary, out)
    print("\n" + table)
    print(f"wrote {out}/episodes.csv, summary.csv, summary.md, summary.json, " + ", ".join(p.name for p in figures))
    return {"summary": summary, "targets": goals}
