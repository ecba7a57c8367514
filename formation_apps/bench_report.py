"""The benchmark's per-policy table and its two figures, from the episode rows of ``formation-env bench``.

Per policy, over its episodes (the scenarios of a suite, or the scenarios and seeds of the named
presets): success rate, formation and cross-track RMS, the episode cost relative to the NMPC's on
the same scenario and seed, and the mean compute per action, each with a 95% interval. Intervals
of means and medians are percentile bootstraps over episodes (``BOOTSTRAP`` resamples from a
seeded ``np.random.default_rng``); the success rate's is the Wilson score interval. Figures: the
trade-off of formation error against mean compute per action (log-log, one point per policy),
and both errors per policy grouped by scenario family (or preset scenario).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from formation_env.rollout import SUCCESS_ERROR

BOOTSTRAP = 10_000  # resamples per interval
REFERENCE = "nmpc"  # the policy costs are divided by
Z95 = 1.959963984540054  # the standard normal's 97.5% quantile
TABLE_FIELDS = (
    "policy",
    "episodes",
    "skipped",
    "success",
    "success_lo",
    "success_hi",
    *(f"{m}{s}" for m in ("formation_error_rms", "cross_track_error_rms") for s in ("", "_lo", "_hi")),
    "cost",
    *(f"cost_ratio_{k}{s}" for k in ("median", "mean") for s in ("", "_lo", "_hi")),
    "cost_ratio_pairs",
    "act_ms_mean",
    "act_ms_mean_lo",
    "act_ms_mean_hi",
)


def bootstrap(values: np.ndarray, rng: np.random.Generator, stat: str = "mean") -> tuple[float, float, float]:
    """``stat`` ("mean" or "median") of ``values`` and its 95% percentile-bootstrap interval (nan when empty)."""
    v = np.asarray(values, dtype=float)
    if len(v) == 0:
        return math.nan, math.nan, math.nan
    f = np.mean if stat == "mean" else np.median
    resampled = f(v[rng.integers(0, len(v), size=(BOOTSTRAP, len(v)))], axis=1)
    lo, hi = np.percentile(resampled, [2.5, 97.5])
    return float(f(v)), float(lo), float(hi)


def wilson(successes: int, n: int) -> tuple[float, float, float]:
    """The rate ``successes / n`` and its 95% Wilson score interval (nan when ``n`` is 0)."""
    if n == 0:
        return math.nan, math.nan, math.nan
    p = successes / n
    centre = (p + Z95**2 / (2 * n)) / (1 + Z95**2 / n)
    half = Z95 * math.sqrt(p * (1 - p) / n + Z95**2 / (4 * n**2)) / (1 + Z95**2 / n)
    return p, max(centre - half, 0.0), min(centre + half, 1.0)


def policy_table(rows: list[dict[str, Any]], seed: int = 0) -> list[dict[str, Any]]:
    """One entry per policy (order of first appearance) over its episodes; see the module docstring.

    The cost of an episode is minus its return; ``cost_ratio_*`` divides it by the reference
    (``REFERENCE``) policy's on the same scenario and seed, over the episodes both ran (nan
    without the reference).
    """
    rng = np.random.default_rng(seed)
    ref = {(r["scenario"], r["seed"]): -r["return"] for r in rows if r["policy"] == REFERENCE and not r["skipped"]}
    out = []
    for policy in dict.fromkeys(r["policy"] for r in rows):
        group = [r for r in rows if r["policy"] == policy]
        run = [r for r in group if not r["skipped"]]
        e: dict[str, Any] = {"policy": policy, "episodes": len(run), "skipped": len(group) - len(run)}
        e["success"], e["success_lo"], e["success_hi"] = wilson(sum(r["success"] > 0 for r in run), len(run))
        for m, src in (("formation_error_rms",) * 2, ("cross_track_error_rms",) * 2, ("act_ms_mean", "act_ms")):
            e[m], e[m + "_lo"], e[m + "_hi"] = bootstrap(np.array([r[src] for r in run]), rng)
        e["cost"] = float(np.mean([-r["return"] for r in run])) if run else math.nan
        pairs = [(-r["return"], ref[(r["scenario"], r["seed"])]) for r in run if (r["scenario"], r["seed"]) in ref]
        ratios = np.array([c / c_ref for c, c_ref in pairs if c_ref > 0])
        e["cost_ratio_pairs"] = len(ratios)
        for stat in ("median", "mean"):
            k = f"cost_ratio_{stat}"
            e[k], e[k + "_lo"], e[k + "_hi"] = bootstrap(ratios, rng, stat)
        out.append(e)
    return out


def group_table(rows: list[dict[str, Any]], key: str, seed: int = 0) -> list[dict[str, Any]]:
    """Per value of ``key`` (``family`` or ``scenario``) and policy: both error RMS, bootstrap 95% intervals."""
    rng = np.random.default_rng(seed)
    out = []
    for group in dict.fromkeys(r[key] for r in rows):
        for policy in dict.fromkeys(r["policy"] for r in rows):
            run = [r for r in rows if r[key] == group and r["policy"] == policy and not r["skipped"]]
            if not run:
                continue
            e: dict[str, Any] = {key: group, "policy": policy, "episodes": len(run)}
            for m in ("formation_error_rms", "cross_track_error_rms"):
                e[m], e[m + "_lo"], e[m + "_hi"] = bootstrap(np.array([r[m] for r in run]), rng)
            out.append(e)
    return out


def _interval(e: dict[str, Any], m: str, fmt: str = ".3g") -> str:
    if math.isnan(e[m]):
        return "n/a"
    return f"{e[m]:{fmt}} [{e[m + '_lo']:{fmt}}, {e[m + '_hi']:{fmt}}]"


def table_markdown(entries: list[dict[str, Any]], what: str) -> str:
    """The per-policy table with its caption; ``what`` says over which episodes (e.g. "60 scenarios")."""
    lines = [
        f"Per policy over {what}: estimate [95% interval]. Success: no termination, formation and "
        "cross-track errors below 0.1 m after the settling time (Wilson interval). Errors: RMS after "
        "settling; cost: minus the episode return, divided by the NMPC's on the same scenario and seed "
        f"(median of the ratios); compute: mean wall time of one act() call for the whole team. Intervals "
        f"of means and medians: percentile bootstrap over episodes, {BOOTSTRAP} resamples, seed 0.",
        "",
        "| policy | episodes | success | formation RMS [m] | cross-track RMS [m] | cost / NMPC | mean ms per action |",
        "|---|---|---|---|---|---|---|",
    ]
    for e in entries:
        if not e["episodes"]:
            continue
        success = f"{e['success']:.0%} [{e['success_lo']:.0%}, {e['success_hi']:.0%}]"
        cells = [
            e["policy"],
            str(e["episodes"]),
            success,
            _interval(e, "formation_error_rms"),
            _interval(e, "cross_track_error_rms"),
            _interval(e, "cost_ratio_median"),
            _interval(e, "act_ms_mean"),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    skipped = [e for e in entries if e["skipped"]]
    if skipped:
        lines.append("")
        lines += [f"{e['policy']}: skipped on {e['skipped']} episodes (observation layout)." for e in skipped]
    return "\n".join(lines) + "\n"


def _colours(policies: list[str]) -> dict[str, Any]:
    from matplotlib import colormaps

    cmap = colormaps["tab10" if len(policies) <= 10 else "tab20"]
    return {p: cmap(i % cmap.N) for i, p in enumerate(policies)}


def _yerr(entries: list[dict[str, Any]], m: str) -> np.ndarray:
    return np.array([[e[m] - e[m + "_lo"] for e in entries], [e[m + "_hi"] - e[m] for e in entries]])


def plot_tradeoff(entries: list[dict[str, Any]], path: Path, title: str) -> Path:
    """Formation RMS against mean compute per action, log-log, one point per policy with both intervals."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    colours = _colours(sorted(e["policy"] for e in entries if e["episodes"]))  # as in plot_groups
    entries = [e for e in entries if e["episodes"]]
    fig = Figure(figsize=(10.0, 5.0), dpi=120, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    markers = "osD^vP*Xhp<>"
    for i, e in enumerate(entries):
        ax.errorbar(
            e["act_ms_mean"],
            e["formation_error_rms"],
            xerr=_yerr([e], "act_ms_mean"),
            yerr=_yerr([e], "formation_error_rms"),
            fmt=markers[i % len(markers)],
            color=colours[e["policy"]],
            markersize=8,
            capsize=3,
            label=f"{e['policy']} (success {e['success']:.0%})",
        )
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.axhline(SUCCESS_ERROR, color="grey", linestyle="--", linewidth=1)
    ax.annotate(
        f"{SUCCESS_ERROR:g} m (success bound)",
        (0.01, SUCCESS_ERROR),
        xycoords=("axes fraction", "data"),
        va="bottom",
        fontsize=8,
    )
    ax.set_xlabel("mean compute per action [ms] (whole team, one core)")
    ax.set_ylabel("formation error RMS after settling [m]")
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    fig.legend(fontsize=8, loc="outside right upper")
    fig.savefig(path)
    return path


def plot_groups(groups: list[dict[str, Any]], key: str, path: Path, title: str) -> Path:
    """Both error RMS per policy, bars grouped by ``key`` (family or scenario), one colour per policy."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    names = list(dict.fromkeys(g[key] for g in groups))
    policies = list(dict.fromkeys(g["policy"] for g in sorted(groups, key=lambda g: g["policy"])))
    colours = _colours(policies)
    fig = Figure(figsize=(max(10.0, 2.0 + 0.25 * len(names) * len(policies)), 6.4), dpi=120, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 1, sharex=True)
    width = 0.8 / len(policies)
    x = np.arange(len(names))
    for ax, (m, label) in zip(
        axes,
        [("formation_error_rms", "formation error RMS [m]"), ("cross_track_error_rms", "cross-track error RMS [m]")],
    ):
        for j, p in enumerate(policies):
            mine = {g[key]: g for g in groups if g["policy"] == p}
            idx = [i for i, n in enumerate(names) if n in mine]
            es = [mine[names[i]] for i in idx]
            ax.bar(
                x[idx] - 0.4 + (j + 0.5) * width,
                [e[m] for e in es],
                width,
                yerr=_yerr(es, m),
                capsize=2,
                color=colours[p],
                label=p,
            )
        ax.set_yscale("log")
        ax.set_ylabel(label)
        ax.grid(True, axis="y", which="both", alpha=0.3)
    axes[1].set_xticks(x, names)
    axes[1].set_xlabel(key)
    fig.suptitle(title, fontsize=10)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=8, loc="outside right upper")
    fig.savefig(path)
    return path


def write_figures(
    policies: list[dict[str, Any]], groups: list[dict[str, Any]], key: str, folder: Path, title: str
) -> list[str]:
    """``tradeoff.png`` and ``families.png`` (or ``scenarios.png``) in ``folder``; returns their names."""
    names = ["tradeoff.png", f"{'families' if key == 'family' else 'scenarios'}.png"]
    plot_tradeoff(policies, folder / names[0], f"Formation error against compute, {title}")
    plot_groups(groups, key, folder / names[1], f"Errors per policy and {key}, {title}")
    return names
