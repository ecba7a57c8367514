"""``formation-env curves``: learning curves of training runs, as the field reports them.

Each run folder is one ``formation-env train --suite train`` run with ``curve_freq`` set: its
``curve.csv`` (:mod:`baselines.curves`) holds the policy's validation episodes every so many
steps. Runs are grouped by label, the folder's name without its ``-s<seed>`` suffix (the runs of
one configuration over seeds). At every evaluation point of a label the score matrix is runs x
validation scenarios:

- success: the mean over runs and scenarios;
- cost: each episode's cost (minus its return) over the NMPC's on the same scenario and seed,
  aggregated by the interquartile mean (IQM);

both with 95% stratified-bootstrap intervals over the runs (rliable's ``get_interval_estimates``).
The NMPC's episodes run here, in worker processes, on the scenarios the curves name.

Writes, whole (``formation_apps.records.output_folder``): ``curves.csv`` (one row per label and point:
steps, mean wall and CPU seconds of training so far, runs, both aggregates and their intervals,
the median formation RMS), ``nmpc.csv`` (the reference episodes) and ``curves.png`` (success
and cost against steps and against wall time).
"""

from __future__ import annotations

import csv
import re
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from formation_apps.arguments import NONNEG_INT, OUT_HELP, CommandArgs, FieldError, arg, check_output

REPS = 2000  # bootstrap resamples
FIELDS = (
    "label",
    "point",
    "steps",
    "wall_s",
    "cpu_s",
    "runs",
    "success",
    "success_lo",
    "success_hi",
    "cost_ratio_iqm",
    "cost_ratio_lo",
    "cost_ratio_hi",
    "formation_error_rms_median",
)


@dataclass(frozen=True)
class CurveArgs(CommandArgs):
    """``formation-env curves``: learning curves of training runs against the NMPC."""

    runs: list[Path] = arg(
        help="run folders of formation-env train --suite train with curve_freq set (each has curve.csv); "
        "labelled by the folder name without -s<seed>",
        positional=True,
    )
    workers: int = arg(0, "processes for the NMPC's reference episodes (0: one per core)", check=NONNEG_INT)
    out: Path = arg(Path("runs/curves"), OUT_HELP)

    def check(self) -> None:
        """The output folder can be written, every run folder holds a curve (:func:`read_curve`)."""
        check_output(self.out)
        for run in self.runs:
            read_curve(run)


def label_of(run: Path) -> str:
    """``ppo-suite-s2`` -> ``ppo-suite``: the runs of one configuration over seeds share it."""
    return re.sub(r"-s\d+$", "", Path(run).name)


def read_curve(run: Path) -> list[dict[str, Any]]:
    """The rows of ``run/curve.csv``, typed; FieldError naming the file if it is missing or not a curve."""
    from baselines.curves import CURVE_FIELDS

    path = Path(run) / "curve.csv"
    if not path.is_file():
        raise FieldError("runs", f"{path} is missing (train with --suite train --set curve_freq=STEPS)")
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        if tuple(reader.fieldnames or ()) != CURVE_FIELDS:
            raise FieldError("runs", f"{path}: expected the columns {', '.join(CURVE_FIELDS)}")
        rows = list(reader)
    if not rows:
        raise FieldError("runs", f"{path} has no evaluation")
    numeric = ("steps", "wall_s", "cpu_s", "n_robots", "return", "success", "formation_error_rms")
    try:
        return [{**r, **{k: float(r[k]) for k in numeric}} for r in rows]
    except ValueError:
        raise FieldError("runs", f"{path}: a value of {', '.join(numeric)} is not a number") from None


def _nmpc_row(scenario: dict[str, Any]) -> dict[str, Any]:
    """One NMPC episode of a validation scenario (a worker task)."""
    from baselines.curves import episode_row
    from controllers import DistributedNMPC
    from formation_env import Scenario

    return episode_row(DistributedNMPC, Scenario.from_dict(scenario))


def reference(names: list[str], workers: int) -> dict[str, dict[str, Any]]:
    """The NMPC's validation episode of every scenario named, by name."""
    from formation_apps.grid import run_grid
    from formation_env.splits import load_suite

    suite = {s.name: s for s in load_suite("validation")}
    unknown = sorted(set(names) - set(suite))
    if unknown:
        raise FieldError("runs", f"scenarios {', '.join(unknown[:3])} are not in the validation suite")
    tasks = [(suite[n].to_dict(),) for n in names]
    outcome = run_grid(tasks, _nmpc_row, workers=workers, desc="NMPC reference", unit="episode")
    if outcome.stopped is not None:
        raise outcome.stopped
    return {row["scenario"]: row for row in outcome.rows}


def aggregate(
    curves: dict[str, list[list[dict[str, Any]]]], ref: dict[str, dict[str, Any]], reps: int = REPS
) -> list[dict[str, Any]]:
    """One row of :data:`FIELDS` per label and evaluation point (``curves``: label -> runs -> rows)."""
    from rliable import library as rly
    from rliable import metrics

    out = []
    for label, runs in curves.items():
        points = [sorted({r["steps"] for r in rows}) for rows in runs]
        if any(p != points[0] for p in points):
            raise FieldError("runs", f"the runs labelled {label} were evaluated at different steps (curve_freq)")
        for k, steps in enumerate(points[0]):
            at = [[r for r in rows if r["steps"] == steps] for rows in runs]
            names = sorted(r["scenario"] for r in at[0])
            if any(sorted(r["scenario"] for r in rows) != names for rows in at):
                raise FieldError("runs", f"the runs labelled {label} used different validation scenarios")
            at = [sorted(rows, key=lambda r: r["scenario"]) for rows in at]
            success = np.array([[r["success"] for r in rows] for rows in at])
            costs = np.array([[-r["return"] / -ref[r["scenario"]]["return"] for r in rows] for rows in at])
            with warnings.catch_warnings():  # rliable 1.2 hands arch a RandomState, which arch 7 deprecates
                warnings.filterwarnings("ignore", "random_state is deprecated", FutureWarning)
                (point, interval) = rly.get_interval_estimates(
                    {"success": success, "cost": costs},
                    lambda x: np.array([metrics.aggregate_mean(x), metrics.aggregate_iqm(x)]),
                    reps=reps,
                    random_state=np.random.RandomState(0),
                )
            out.append(
                {
                    "label": label,
                    "point": k,
                    "steps": int(steps),
                    "wall_s": float(np.mean([rows[0]["wall_s"] for rows in at])),
                    "cpu_s": float(np.mean([rows[0]["cpu_s"] for rows in at])),
                    "runs": len(at),
                    "success": float(point["success"][0]),
                    "success_lo": float(interval["success"][0, 0]),
                    "success_hi": float(interval["success"][1, 0]),
                    "cost_ratio_iqm": float(point["cost"][1]),
                    "cost_ratio_lo": float(interval["cost"][0, 1]),
                    "cost_ratio_hi": float(interval["cost"][1, 1]),
                    "formation_error_rms_median": float(
                        np.median([r["formation_error_rms"] for rows in at for r in rows])
                    ),
                }
            )
    return out


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    """Success and cost / NMPC against steps and against wall time, one line per label, intervals shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(10, 7), sharey="row")
    for label in dict.fromkeys(r["label"] for r in rows):
        mine = [r for r in rows if r["label"] == label]
        runs = mine[0]["runs"]
        for col, x in enumerate(("steps", "wall_s")):
            xs = np.array([r[x] for r in mine]) / (1e6 if x == "steps" else 60.0)
            for row, (y, lo, hi) in enumerate(
                (("success", "success_lo", "success_hi"), ("cost_ratio_iqm", "cost_ratio_lo", "cost_ratio_hi"))
            ):
                ax = axes[row, col]
                (line,) = ax.plot(xs, [r[y] for r in mine], label=f"{label} ({runs} runs)")
                ax.fill_between(xs, [r[lo] for r in mine], [r[hi] for r in mine], color=line.get_color(), alpha=0.2)
    axes[0, 0].set_ylabel("success on the validation suite")
    axes[1, 0].set_ylabel("cost / NMPC (IQM)")
    axes[1, 0].set_yscale("log")
    axes[1, 0].axhline(1.0, color="k", lw=0.8, ls=":")
    axes[1, 1].axhline(1.0, color="k", lw=0.8, ls=":")
    axes[1, 0].set_xlabel("environment steps (robot steps) [millions]")
    axes[1, 1].set_xlabel("training wall time [min]")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("Learning curves: mean success and IQM cost, 95% stratified-bootstrap intervals over runs")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def curves(args: CurveArgs) -> Path:
    """Read the runs, run the NMPC reference, aggregate, write the output folder; returns it."""
    from formation_apps.records import csv_text, output_folder, write_text

    check_output(args.out)
    grouped: dict[str, list[list[dict[str, Any]]]] = {}
    for run in args.runs:
        grouped.setdefault(label_of(run), []).append(read_curve(run))
    names = sorted({r["scenario"] for runs in grouped.values() for rows in runs for r in rows})
    ref = reference(names, args.workers)
    rows = aggregate(grouped, ref)
    with output_folder(args.out) as staging:
        write_text(csv_text(rows, FIELDS), staging / "curves.csv")
        write_text(csv_text([ref[n] for n in names], tuple(ref[names[0]])), staging / "nmpc.csv")
        plot(rows, staging / "curves.png")
    print(f"{'label':<20} {'runs':>4} {'steps':>12} {'wall min':>9} {'success':>18} {'cost / NMPC (IQM)':>22}")
    for label in grouped:
        last = [r for r in rows if r["label"] == label][-1]
        print(
            f"{label:<20} {last['runs']:>4} {last['steps']:>12,} {last['wall_s'] / 60:>9.1f} "
            f"{last['success']:>6.0%} [{last['success_lo']:.0%}, {last['success_hi']:.0%}] "
            f"{last['cost_ratio_iqm']:>8.2f} [{last['cost_ratio_lo']:.2f}, {last['cost_ratio_hi']:.2f}]"
        )
    print(f"wrote {args.out}")
    return Path(args.out)
