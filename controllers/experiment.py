"""The paper's experiment (Sec. IV) with the distributed NMPC: run it, summarise it, draw it."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np

from controllers.nmpc import DistributedNMPC, check_stability_conditions
from formation_env.env import FormationParallelEnv
from formation_env.plots import animation, overview_figure, paper_figures, write_json, write_steps_csv
from formation_env.rollout import run_episode

PAPER = {"formation_time_s": 8.4, "update_s": 0.12}  # Sec. IV: formation by ~8.4 s, ~0.12 s per update


def run_experiment(scenario: str = "paper-triangle", horizon: int = 3, duration: float = 30.0, solver: str = "auto",
                   seed: int = 0, out: str | Path = "runs/experiment", gif: bool = True, settle: float = 10.0,
                   progress: bool = True) -> dict[str, Any]:  # fmt: skip
    """Run the distributed NMPC on ``scenario`` for ``duration`` seconds; write figures and metrics.

    Returns:
        The summary written to ``metrics.json``.
    """
    if not duration > 0:
        raise ValueError(f"duration: expected a positive number of seconds, got {duration!r}")
    probe = FormationParallelEnv(scenario=scenario)
    steps = max(int(round(duration / probe.config.dt)), 1)
    probe.reset(seed=seed)  # compiles (or loads) the env's kernels before the clock starts
    probe.step({a: np.zeros(4, dtype=np.float32) for a in probe.agents})
    env = FormationParallelEnv(scenario=scenario, max_steps=steps)
    policy = DistributedNMPC(env, horizon=horizon, solver=solver)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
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
    files = paper_figures(env.config, ep, out) if env.config.n_robots >= 2 else []
    files.append(overview_figure(env.config, ep, [0.0, 8.4, 18.3], out / "overview.png"))
    files.append(lemma1_figure(env.config, ep, policy.j_sigma, lemma["bound"], out / "fig7b_lemma1.png"))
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
        # Lemma 1 along the loop; J_Sigma* is the true cost of (11), (10) integrated plus (12),
        # without the solver's scaling and without the soft terminal-region penalty
        "lemma1": {**lemma, "xi": policy.xi},
        "j_sigma": [None if not np.isfinite(v) else float(v) for v in policy.j_sigma],
        "paper": PAPER,
        "config": dataclasses.asdict(env.config),
    }
    files.append(write_json(record, out / "metrics.json"))
    _print_summary(record, settle)
    print("wrote " + ", ".join(str(f) for f in files))
    return record


def _inner_is_slowest(env: FormationParallelEnv, speeds: list[float]) -> bool:
    """On a loop turning left, robots with the largest offset q are inside and must be slowest."""
    q = np.asarray(env.config.offsets)
    inner = np.flatnonzero(q == q.max())
    outer = np.flatnonzero(q < q.max())
    return bool(len(outer) == 0 or max(speeds[i] for i in inner) < min(speeds[i] for i in outer))


def _print_summary(record: dict[str, Any], settle: float) -> None:
    s = record["summary"]
    print(f"\n{record['scenario']}, seed {record['seed']}: {s['steps']} steps ({s['simulated_s']:.1f} s simulated) "
          f"in {s['wall_s']:.1f} s, {s['real_time_factor']:.1f}x real time")  # fmt: skip
    print(f"{'':38s} {'this run':>12s} {'paper':>10s}")
    formed = "never" if s["formation_time_s"] is None else f"{s['formation_time_s']:.2f} s"
    print(f"{'formation reached (errors < 0.05 m)':38s} {formed:>12s} {'~8.4 s':>10s}")
    print(f"{'update time per robot (mean)':38s} {s['solve_ms_mean']:9.2f} ms {'~120 ms':>10s}")
    print(f"{'update time per robot (median)':38s} {s['solve_ms_median']:9.2f} ms")
    print(f"{'update time per robot (p99 / max)':38s} {s['solve_ms_p99']:9.2f} ms {s['solve_ms_max']:7.2f} ms")
    print(f"{'time outside the solvers':38s} {100 * s['outside_solvers']:9.1f} %")
    print(f"after {settle:g} s: {'RMS':>26s} {'max':>10s}")
    for name in ("formation_error", "cross_track_error", "heading_error", "speed_error"):
        print(f"  {name:30s} {s[name + '_rms']:10.4f} {s[name + '_max']:10.4f}")
    print(f"mean speed per robot [m/s]: {s['mean_speed_per_robot']} (inner robot slowest: {s['inner_robot_slowest']})")
    print(
        f"solves the fast solver left to IPOPT: {s['solver_rescues']}; "
        f"failures (fell back to the shifted plan): {s['solver_failures']}"
    )
    lem = record["lemma1"]
    print(f"Lemma 1: J_Sigma* rose in {lem['rises']} of {lem['updates_checked']} updates, beyond delta^2 xi = "
          f"{lem['bound']:.3g} in {lem['violations']} (largest rise {lem['max_rise']:.3g}; beyond the sharper "
          f"-dt sum L_i + delta^2 xi in {lem['violations_sharp']})")  # fmt: skip


def lemma1_figure(config: Any, ep: Any, j_sigma: np.ndarray, bound: float, path: Path) -> Path:
    """Beside Fig. 7: the formation errors, ``J_Sigma*`` of eq. (16) per update, and its rise per
    update against Lemma 1's ``delta^2 xi``."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 3.6), dpi=110, layout="constrained")
    ax_e, ax_j, ax_d = fig.subplots(1, 3)
    t = ep.time
    p = config.resolved_path
    for i, j, pij in config.edges:
        ax_e.plot(t, p.wrap_difference(ep.s[:, i] - ep.s[:, j] + pij), label=f"e_{i + 1}{j + 1}")
    ax_e.axhline(0.0, color="0.5", lw=0.6)
    ax_e.set(xlabel="t [s]", ylabel="[m]", title="formation errors (Fig. 7)")
    ax_e.legend(fontsize=7)
    tk = np.arange(len(j_sigma)) * config.dt
    ax_j.semilogy(tk, j_sigma)
    ax_j.set(xlabel="t_k [s]", title="J_Sigma* (eq. (16))")
    rise = np.diff(j_sigma)
    ax_d.plot(tk[1:], rise, ".", ms=3, label="J_Sigma*(t_k+1) - J_Sigma*(t_k)")
    ax_d.axhline(bound, color="r", lw=0.8, label="delta^2 xi (Lemma 1)")
    ax_d.set_yscale("symlog", linthresh=1e-8)
    ax_d.set(xlabel="t_k [s]", title="rise per update")
    ax_d.legend(fontsize=7)
    fig.savefig(path)
    return path
