"""The paper's experiment (Sec. IV) with the distributed NMPC: run it, summarise it, draw it."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controllers.nmpc import DistributedNMPC, check_stability_conditions
from controllers.nmpc.checks import SOLVER_NAMES
from controllers.nmpc.lemma import RESOLVED
from formation_apps.arguments import (
    NONNEG,
    NONNEG_INT,
    OUT_HELP,
    POSITIVE,
    POSITIVE_INT,
    SETTLE_HELP,
    EpisodeArgs,
    arg,
)
from formation_apps.figures import animation, lemma1_figure, overview_figure, paper_figures
from formation_apps.records import output_folder, write_json, write_steps_csv
from formation_env.core.runtime.jit import compiled
from formation_env.core.sim import compile_kernels
from formation_env.parallel import FormationParallelEnv
from formation_env.rollout import run_episode
from formation_env.scenarios import SCENARIOS

PAPER = {"formation_time_s": 8.4, "update_s": 0.12}  # Sec. IV: formation by ~8.4 s, ~0.12 s per update
SNAPSHOT_TIMES = (0.0, 8.4, 18.3)  # [s] the times of the paper's Fig. 5


@dataclass(frozen=True)
class ExperimentArgs(EpisodeArgs):
    """``formation-env experiment``: the paper's experiment with the distributed NMPC."""

    scenario: str = arg("paper-triangle", choices=sorted(SCENARIOS))
    horizon: int = arg(3, "prediction horizon in control periods (paper: 3)", check=POSITIVE_INT)
    duration: float = arg(30.0, "[s] simulated time", check=POSITIVE)
    solver: str = arg(
        "auto",
        "auto: the Gauss-Newton SQP (qrqp up to horizon 5, HPIPM beyond), IPOPT as its rescue",
        choices=SOLVER_NAMES,
    )
    seed: int = arg(0, "the episode's seed (env.reset)", check=NONNEG_INT)
    settle: float | None = arg(None, SETTLE_HELP, check=NONNEG)  # < duration
    out: Path = arg(Path("runs/experiment"), OUT_HELP)
    gif: bool = arg(True, "skip the GIF (faster)", flag="--no-animation")  # write animation.gif
    progress: bool = arg(True, cli=False)  # a progress bar over the steps


def run_experiment(**kwargs: Any) -> dict[str, Any]:
    """Run the distributed NMPC on ``scenario`` for ``duration`` seconds; write figures and metrics.

    Takes the fields of :class:`ExperimentArgs` as keywords. The folder ``out`` is written whole: an
    interrupted run leaves the old one as it was.

    Returns:
        The summary written to ``metrics.json``.
    """
    return experiment(ExperimentArgs(**kwargs))


def experiment(args: ExperimentArgs) -> dict[str, Any]:
    """:func:`run_experiment` of checked arguments."""
    args = args.resolved()
    with output_folder(args.out) as staging:
        record, files = _run(
            args.scenario,
            args.horizon,
            args.duration,
            args.solver,
            args.seed,
            staging,
            args.gif,
            args.settle,
            args.progress,
        )
    print("wrote " + ", ".join(str(args.out / f.name) for f in files))
    return record


def _warm_controller(scenario: str, horizon: int, solver: str) -> subprocess.Popen | None:
    """A process that builds the experiment's controller once (and exits), or None where that cannot start."""
    code = (
        "from controllers.nmpc import DistributedNMPC; from formation_env.parallel import FormationParallelEnv; "
        f"DistributedNMPC(FormationParallelEnv(scenario={scenario!r}), horizon={horizon!r}, solver={solver!r})"
    )
    try:
        return subprocess.Popen(
            [sys.executable, "-c", code],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
    except OSError:
        return None


def _run(
    scenario: str,
    horizon: int,
    duration: float,
    solver: str,
    seed: int,
    out: Path,
    gif: bool,
    settle: float,
    progress: bool,
) -> tuple[dict[str, Any], list[Path]]:
    """The experiment, writing into ``out`` (the staging folder); returns the record and the files."""
    # before the clock starts: the simulator's kernels here, the controller's in a second process at the
    # same time (compilation holds the GIL, so a thread would not overlap it), which fills the disk caches
    # that the controller below then loads (on a fresh machine ~10 s less to wait on 2 cores)
    warm = _warm_controller(scenario, horizon, solver)
    try:
        compile_kernels()
    finally:
        if warm is not None:
            try:
                if compiled():  # a cold machine: the controller's caches are being filled; else nothing to wait for
                    warm.wait(timeout=300)
            except subprocess.TimeoutExpired:
                pass  # the controller below builds what is missing
            finally:
                warm.kill()  # a no-op once it has exited; Ctrl-C here leaves no process behind
                warm.wait()
    env = FormationParallelEnv(scenario=scenario)
    steps = max(int(round(duration / env.config.dt)), 1)
    env = FormationParallelEnv(scenario=scenario, max_steps=steps)
    policy = DistributedNMPC(env, horizon=horizon, solver=solver)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=steps, desc=f"{scenario}: distributed NMPC (H={horizon}, {policy.solver})", unit="step")
    start = time.perf_counter()
    ep = run_episode(env, policy, seed=seed, progress=bar)
    wall = time.perf_counter() - start
    if bar is not None:
        bar.close()
    summary = ep.summary(settle=settle)
    stats = policy.stats
    solve = np.concatenate([r.solve_ms for r in policy.robots])
    lemma = policy.lemma1()
    summary.update(
        {
            "simulated_s": len(ep.reward) * env.config.dt,
            "wall_s": wall,
            "real_time_factor": len(ep.reward) * env.config.dt / wall,
            # the share of the closed loop's wall time spent outside the solver calls
            "outside_solvers": 1.0 - float(solve.sum()) / 1e3 / wall,
            "solve_ms_mean": float(solve.mean()),
            "solve_ms_median": float(np.median(solve)),
            "solve_ms_p95": float(np.percentile(solve, 95)),
            "solve_ms_p99": float(np.percentile(solve, 99)),
            "solve_ms_max": float(solve.max()),
            "converged": float(np.mean([s["converged"] for s in stats.values()])),
            "solver_failures": int(sum(s["failures"] for s in stats.values())),
            "solver_rescues": int(sum(s["rescues"] for s in stats.values())),
            "inner_robot_slowest": _inner_is_slowest(env, summary["mean_speed_per_robot"]),
        }
    )
    stability = check_stability_conditions(policy.weights, env.config.graph, env.config.dt, horizon)
    files = paper_figures(env.config, ep, out, SNAPSHOT_TIMES) if env.config.n_robots >= 2 else []
    files.append(overview_figure(env.config, ep, SNAPSHOT_TIMES, out / "overview.png"))
    files.append(lemma1_figure(env.config, ep, lemma, out / "fig7b_lemma1.png"))
    files.append(write_steps_csv(ep, out / "steps.csv"))
    if gif:
        files.append(animation(env.config, ep, out / "animation.gif"))
    record = {
        "scenario": scenario,
        "seed": seed,
        "horizon": horizon,
        "solver": policy.solver,
        "summary": summary,
        "per_robot": stats,
        "stability": {"holds": stability.holds, "delta_max_s": stability.delta_max, "inputs": stability.inputs},
        # Lemma 1 along the loop with the proof's measured terms (controllers/nmpc/lemma.py); J_Sigma*
        # is the true cost of (11), (10) integrated plus (12), without the solver's scaling and
        # without the soft terminal-region penalty
        "lemma1": {
            **lemma.summary(),
            "per_update": {
                name: [float(v) for v in getattr(lemma, name)]
                for name in ("j_sigma", "rise", "stage", "coupling", "terminal", "suboptimality", "mismatch")
            }
            | {"steps": [int(k) for k in lemma.steps]},
        },
        "j_sigma": [None if not np.isfinite(v) else float(v) for v in policy.j_sigma],
        "paper": PAPER,
        "config": dataclasses.asdict(env.config),
    }
    files.append(write_json(record, out / "metrics.json"))
    _print_summary(record, settle)
    return record, files


def _inner_is_slowest(env: FormationParallelEnv, speeds: list[float]) -> bool:
    """On a loop turning left, robots with the largest offset q are inside and must be slowest."""
    q = np.asarray(env.config.offsets)
    inner = np.flatnonzero(q == q.max())
    outer = np.flatnonzero(q < q.max())
    return bool(len(outer) == 0 or max(speeds[i] for i in inner) < min(speeds[i] for i in outer))


def _print_summary(record: dict[str, Any], settle: float) -> None:
    s = record["summary"]
    print(
        f"\n{record['scenario']}, seed {record['seed']}: {s['steps']} steps ({s['simulated_s']:.1f} s simulated) "
        f"in {s['wall_s']:.1f} s, {s['real_time_factor']:.1f}x real time"
    )
    print(f"{'':38s} {'this run':>12s} {'paper':>10s}")
    formed = "never" if s["formation_time_s"] is None else f"{s['formation_time_s']:.2f} s"
    paper = record["paper"]
    print(
        f"{'formation reached (errors < 0.05 m)':38s} {formed:>12s} {'~' + format(paper['formation_time_s'], 'g') + ' s':>10s}"
    )
    print(
        f"{'update time per robot (mean)':38s} {s['solve_ms_mean']:9.2f} ms {'~' + format(1e3 * paper['update_s'], 'g') + ' ms':>10s}"
    )
    print(f"{'update time per robot (median)':38s} {s['solve_ms_median']:9.2f} ms")
    print(f"{'update time per robot (p99 / max)':38s} {s['solve_ms_p99']:9.2f} ms {s['solve_ms_max']:7.2f} ms")
    print(f"{'time outside the solvers':38s} {100 * s['outside_solvers']:9.1f} %")
    print(f"after {settle:g} s: {'RMS':>26s} {'max':>10s}")
    for name in ("formation_error", "cross_track_error", "heading_error", "speed_error"):
        print(f"  {name:30s} {s[name + '_rms']:10.3g} {s[name + '_max']:10.3g}")
    print(f"mean speed per robot [m/s]: {s['mean_speed_per_robot']} (inner robot slowest: {s['inner_robot_slowest']})")
    print(
        f"solves the fast solver left to IPOPT: {s['solver_rescues']}; "
        f"failures (fell back to the shifted plan): {s['solver_failures']}"
    )
    lem = record["lemma1"]
    by = f", by a median {100 * lem['outside_median_of_j_sigma']:.0f}% of J_Sigma*" if lem["outside"] else ""
    print(
        f"Lemma 1, the proof's inequality rise <= -stage + coupling with measured terms: outside in "
        f"{lem['outside']} of {lem['updates_checked']} updates ({100 * lem['outside_share']:.1f}%{by}; "
        f"{lem['outside_resolved']} of the {lem['resolved']} where J_Sigma* is above {RESOLVED:g}); terms > 0: "
        f"terminal in {lem['terminal_positive']} "
        f"(max {lem['terminal_max']:.3g}), suboptimality in {lem['suboptimality_positive']}; |mismatch| <= "
        f"{lem['mismatch_max']:.3g}; the terminal state outside (15) in {lem['terminal_region_outside']} of "
        f"{lem['robot_updates']} robot-updates"
    )
    print(
        f"  xi of eq. (17): {lem['xi']:.3g} (illustrative rho_max = 1), {lem['xi_measured']:.3g} (measured rho = "
        f"{lem['rho_measured']:.3g}, kappa = {lem['kappa']:g}; realised kappa {lem['kappa_realised']:.3g}); rises "
        f"beyond delta^2 xi: {lem['beyond_bound']} / {lem['beyond_bound_measured']} (realised coupling change <= "
        f"{lem['coupling_max']:.3g})"
    )
    print(
        f"  the applied action against the plan at t_k+1: pose {lem['pose_error_max']:.2g}, phi_e "
        f"{lem['phi_error_max']:.2g} rad, eta {lem['eta_error_max']:.2g} m/s"
    )
