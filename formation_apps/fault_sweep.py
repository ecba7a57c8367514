"""``formation-env faults``: the NMPC and the learned policies under communication, timing and sensing faults.

Every fault is a *case* run over the same seeds as the fault-free run of the same policy; its
score is the formation RMS after ``settle`` seconds, averaged over seeds, beside its ratio to the
fault-free run of the same seed (the mean of the per-seed ratios, their range kept too). The
targets judge the RMS itself (:data:`TARGETS`), in the configuration their limits are set for (the
default paper-triangle run; another scenario, duration or settling time is not judged). The sweep:

- NMPC communication (:class:`~controllers.nmpc.network.Network`): message loss 0 to 0.5 x delay 0
  to 5 updates (the heat map), bursts of loss, a switching topology.
- NMPC timing (:class:`~controllers.nmpc.comm_faults.UpdateSchedule`): clock jitter up to half a period
  (with and without the latency compensation), skipped updates, robots on their own periods.
- The env's faults (:mod:`formation_env.core.model.injected_faults`), for every policy alike: pose noise, a
  delay on the neighbour part of the observation, computation latency.

Learned policies exchange no messages (each acts on its own observation), so the network and
schedule faults do not apply to them: the table marks those rows ``n/a``. Episodes run in worker
processes (one thread each). Files, each written atomically: ``episodes.csv``, ``summary.csv``,
``summary.md``, ``summary.json`` (with the fault targets, met or not), ``loss_delay.png``
and ``env_faults.png``.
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
    SETTLE_HELP,
    WORKERS_HELP,
    Check,
    EpisodeArgs,
    arg,
    check_output,
    default_settle,
)
from formation_apps.grid import Outcome, run_grid, write_results
from formation_apps.records import csv_text, json_text
from formation_env.rollout import SETTLE_TIME
from formation_env.scenarios import SCENARIOS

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
    ("heading noise 0.02 rad", {"heading_noise": 0.02}),
    ("neighbour noise 0.02 m", {"neighbour_noise": 0.02}),
    ("neighbour delay 2", {"neighbour_delay": 2}),
    ("neighbour delay 5", {"neighbour_delay": 5}),
    ("wheel noise 0.05 m/s", {"wheel_noise": 0.05}),
    ("latency 0.5", {"latency": 0.5}),
    ("latency 1", {"latency": 1.0}),
    ("latency jitter 0.5", {"latency_jitter": 0.5}),
)
# The fault targets: (label, case, largest formation RMS under the fault [m]). They are absolute: the
# NMPC's fault-free RMS is micrometres, so a ratio to it measures how close to perfect the fault-free
# run is rather than how the fault degrades the formation. The limits are the ratios first set (2x,
# 1.25x, 1.5x) times the fault-free RMS they were set against, 7.81 mm (the paper's terminal ingredient).
TARGETS = (
    ("50% loss, 5-update delay", "loss 0.5 delay 5", 0.0156),
    ("30% loss, 2-update delay", "loss 0.3 delay 2", 0.0098),
    # asynchronous updates: each update's action takes effect a random U(0, 0.5) periods late
    ("asynchronous updates, jitter up to half a period", "latency jitter 0.5", 0.0117),
)


MET = {True: "yes", False: "NO", None: "not judged"}
QUICK = {"seeds": 1, "duration": 6.0, "settle": 3.0}  # the defaults of --quick
DEFAULTS = {"seeds": 3, "duration": 30.0, "settle": SETTLE_TIME}


@dataclass(frozen=True)
class FaultArgs(EpisodeArgs):
    """``formation-env faults``: the sweep's options; ``None`` takes the default (``QUICK``'s with ``quick``)."""

    policies: list[str] = arg(
        [], "nmpc and/or model folders (default: nmpc + the models in models/ that fit the scenario)"
    )
    seeds: int | None = arg(
        None, "seeds 1..SEEDS (default: 3)", check=Check(lambda v: 1 <= v <= 1000, "a number of seeds from 1 to 1000")
    )
    duration: float | None = arg(
        None, "[s] per episode (default: 30)", check=Check(lambda v: 0 < v <= 3600, "seconds in (0, 3600]")
    )
    settle: float | None = arg(None, SETTLE_HELP, check=NONNEG)  # the formation RMS is taken after this; < duration
    scenario: str = arg("paper-triangle", choices=sorted(SCENARIOS))
    workers: int = arg(0, WORKERS_HELP, check=NONNEG_INT)
    out: Path = arg(Path("runs/faults"), OUT_HELP)
    quick: bool = arg(False, "defaults of 1 seed, 6 s episodes, a corner of each sweep (for tests)")

    def resolved(self) -> FaultArgs:
        """Defaults filled in (the policies: nmpc and the shipped models that fit the scenario)."""
        from formation_apps.bench import fitting_models

        defaults, new = QUICK if self.quick else DEFAULTS, {}
        if self.settle is None and self.duration is not None:  # the default, or half of a shorter episode
            new["settle"] = default_settle(self.duration, defaults["settle"])
        new |= {key: value for key, value in defaults.items() if getattr(self, key) is None and key not in new}
        if not self.policies:
            new["policies"] = ["nmpc", *fitting_models(self.scenario)]
        return replace(self, **new)

    def check(self) -> None:
        """Of the resolved arguments: the output folder can be written, every policy is one (:func:`check_policies`)."""
        check_output(self.out)
        check_policies(self)


def check_policies(args: FaultArgs) -> None:
    """Before any episode: every name is ``nmpc`` or a model folder that loads whole and fits the scenario."""
    from formation_apps.bench import BenchArgs
    from formation_apps.bench import check_policies as check_models

    learned = [p for p in args.policies if p != "nmpc"]
    if learned:
        check_models(BenchArgs(policies=learned, scenarios=[args.scenario]))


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
        from controllers.nmpc.comm_faults import UpdateSchedule

        policy: Any = DistributedNMPC(
            env,
            network=Network(env.config.graph.neighbours, **case["network"]),
            schedule=UpdateSchedule(**case["schedule"]),
        )
    else:
        from formation_apps.bench import make_policy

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


def run_all(args: FaultArgs, progress: bool = True) -> Outcome:
    """Every episode (:func:`formation_apps.grid.run_grid`), rows sorted by policy (NMPC first), family, fault, seed."""
    tasks = [
        (c, seed, args.scenario, args.duration, args.settle) for c in cases(args) for seed in range(1, args.seeds + 1)
    ]
    outcome = run_grid(tasks, run_case, workers=args.workers, desc="fault episodes", unit="ep", progress=progress)
    order = ["none", "loss x delay", "bursts", "topology", "asynchrony", "env"]
    outcome.rows.sort(
        key=lambda r: (r["policy"] != "nmpc", r["policy"], order.index(r["family"]), r["fault"], r["seed"])
    )
    return outcome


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


def judged(args: FaultArgs) -> bool:
    """Whether ``args`` is the configuration the targets' limits were set for (the default one)."""
    return (args.scenario, args.duration, args.settle) == ("paper-triangle", DEFAULTS["duration"], DEFAULTS["settle"])


def targets(summary: list[dict[str, Any]], judge: bool = True) -> list[dict[str, Any]]:
    """The NMPC's fault targets; ``met`` is None where not ``judge`` (another scenario, duration or settle)."""
    by_fault = {e["fault"]: e for e in summary if e["policy"] == "nmpc"}
    out = []
    for label, fault, limit in TARGETS:
        e = by_fault.get(fault)
        rms = e["formation_rms"] if e else float("nan")
        out.append(
            {
                "target": label,
                "case": fault,
                "limit": limit,
                "formation_rms": rms,
                "ratio": e["ratio"] if e else float("nan"),
                "met": bool(e is not None and rms <= limit) if judge else None,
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
            f"| {e['policy']} | {e['family']} | {e['fault']} | {1e3 * e['formation_rms']:.3g} | "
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
    lines += [
        "",
        "| target (NMPC) | limit: formation RMS [mm] | measured [mm] | ratio | met |",
        "|---|---|---|---|---|",
    ]
    lines += [
        f"| {g['target']} | {1e3 * g['limit']:.3g} | "
        + (
            f"{1e3 * g['formation_rms']:.3g} | {g['ratio']:.2f}x | {MET[g['met']]} |"
            if np.isfinite(g["formation_rms"])
            else "not run | - | - |"
        )
        for g in goals
    ]
    if any(g["met"] is None for g in goals):
        lines += [
            "",
            f"(Not judged: the limits are set for paper-triangle, {DEFAULTS['duration']:g} s episodes and the "
            f"errors after {DEFAULTS['settle']:g} s.)",
        ]
    return "\n".join(lines) + "\n"


def _save(fig: Any, path: Path) -> Path:
    """Save a figure (into the staging folder of :func:`formation_apps.records.output_folder`, moved whole)."""
    fig.savefig(path)
    return path


def plot(summary: list[dict[str, Any]], out: Path) -> list[Path]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import LogNorm
    from matplotlib.figure import Figure

    paths = []
    grid = {  # [mm]
        e["fault"]: 1e3 * e["formation_rms"]
        for e in summary
        if e["policy"] == "nmpc" and e["family"] in ("loss x delay", "none")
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
        positive = m[np.isfinite(m) & (m > 0)]
        norm = LogNorm(positive.min(), positive.max()) if positive.size and positive.max() > positive.min() else None
        im = ax.imshow(m, origin="lower", cmap="viridis", aspect="auto", norm=norm)
        ax.set_xticks(range(len(delays)), [str(d) for d in delays])
        ax.set_yticks(range(len(losses)), [f"{lo:g}" for lo in losses])
        ax.set_xlabel("delay [updates]")
        ax.set_ylabel("message loss probability")
        ax.set_title("NMPC: formation RMS [mm]", fontsize=9)
        for (i, j), v in np.ndenumerate(m):
            ax.text(j, i, f"{v:.2g}", ha="center", va="center", fontsize=7, color="w")
        fig.colorbar(im, ax=ax)
        paths.append(_save(fig, out / "loss_delay.png"))
    env = [e for e in summary if e["family"] in ("none", "env")]
    if env:
        faults = list(dict.fromkeys(e["fault"] for e in env))
        policies = list(dict.fromkeys(e["policy"] for e in env))
        fig = Figure(figsize=(max(6.0, 1.3 * len(faults)), 3.8), dpi=110, layout="constrained")
        FigureCanvasAgg(fig)
        ax = fig.subplots()
        width = 0.8 / len(policies)
        for k, p in enumerate(policies):
            vals = {e["fault"]: 1e3 * e["formation_rms"] for e in env if e["policy"] == p}
            ax.bar(np.arange(len(faults)) + k * width, [vals.get(f, np.nan) for f in faults], width, label=p)
        ax.set_xticks(np.arange(len(faults)) + 0.4 - width / 2, faults, fontsize=7, rotation=20)
        ax.set_yscale("log")
        ax.set_ylabel("formation RMS [mm]")
        ax.set_title("fault-free and env faults, every policy", fontsize=9)
        ax.legend(fontsize=6)
        paths.append(_save(fig, out / "env_faults.png"))
    return paths


def run_faults(args: FaultArgs, progress: bool = True) -> dict[str, Any]:
    """Run the sweep and write its files (the folder whole); returns the summary and the targets.

    Raises:
        ValueError: a bad option or model folder, before any episode runs.
        KeyboardInterrupt: after writing the episodes finished so far, marked partial.
    """
    args = args.resolved()
    args.check()
    outcome = run_all(args, progress)
    summary = summarise(outcome.rows)
    goals = targets(summary, judged(args))
    table = outcome.note() + markdown(summary, goals, args)
    record = {**outcome.status(), "args": {**asdict(args), "out": str(args.out)}, "summary": summary, "targets": goals}
    files = {
        "episodes.csv": csv_text(outcome.rows),
        "summary.csv": csv_text(summary),
        "summary.md": table,
        "summary.json": json_text(record),
    }
    names = write_results(
        args.out, files, figures=lambda folder: [p.name for p in plot(summary, folder)] if summary else []
    )
    outcome.finish(table, f"{args.out}/" + ", ".join(names))
    return {"summary": summary, "targets": goals}
