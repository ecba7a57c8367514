"""``formation-env bench --suite NAME``: the scenarios of a named suite, and the summary per scenario family.

Each scenario of the suite (:mod:`formation_env.splits`) is one episode per policy, seeded with
the scenario's own seed. Summaries over scenarios, per family and policy: success rate, and mean
with 95% confidence half-width (Student t) of every metric. Learned models whose observation size
does not fit a scenario are skipped there, and the tables say how often.
"""

from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np

from formation_env.families import FAMILIES, Scenario
from formation_env.splits import load_suite

QUICK_PER_FAMILY = 1  # --quick: the first scenario of every family


def suite_scenarios(name: str, quick: bool = False) -> list[Scenario]:
    """The suite's scenarios (with ``quick``: the first of each family)."""
    scenarios = load_suite(name)
    if not quick:
        return scenarios
    seen: Counter[str] = Counter()
    out = []
    for s in scenarios:
        if seen[s.family] < QUICK_PER_FAMILY:
            out.append(s)
            seen[s.family] += 1
    return out


def family_summary(rows: list[dict[str, Any]], metrics: tuple[str, ...]) -> list[dict[str, Any]]:
    """Per family and policy, over the scenarios run: counts, and mean and 95% CI of every metric."""
    from scipy import stats

    out = []
    families = [f for f in FAMILIES if any(r.get("family") == f for r in rows)]
    for family in [*families, "all"]:
        mine = [r for r in rows if family in ("all", r.get("family"))]
        for policy in sorted({r["policy"] for r in mine}):
            group = [r for r in mine if r["policy"] == policy]
            run = [r for r in group if not r["skipped"]]
            entry: dict[str, Any] = {
                "family": family,
                "policy": policy,
                "scenarios": len(run),
                "skipped": len(group) - len(run),
            }
            for m in metrics:
                v = np.array([r[m] for r in run], dtype=float)
                ok = len(v) > 1
                half = float(stats.t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / np.sqrt(len(v))) if ok else float("nan")
                entry[m], entry[m + "_ci95"] = (float(v.mean()) if len(v) else float("nan")), half
            out.append(entry)
    return out


def family_markdown(summary: list[dict[str, Any]], suite: str, duration: float, settle: float) -> str:
    lines = [
        f"Suite {suite!r}: one episode of {duration:g} s per scenario, errors after {settle:g} s; "
        "mean ± 95% CI over scenarios.",
        "",
        "| family | policy | scenarios | success | formation RMS [m] | cross-track RMS [m] | return | mean ms per action |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for e in summary:
        if not e["scenarios"]:
            continue
        cells = [f"{e[m]:.4g} ± {e[m + '_ci95']:.2g}" for m in ("formation_error_rms", "cross_track_error_rms")]
        cells += [f"{e[m]:.4g} ± {e[m + '_ci95']:.2g}" for m in ("return", "act_ms")]
        lines.append(
            f"| {e['family']} | {e['policy']} | {e['scenarios']} | {e['success']:.0%} | " + " | ".join(cells) + " |"
        )
    skipped = [e for e in summary if e["family"] == "all" and e["skipped"]]
    if skipped:
        lines.append("")
        for e in skipped:
            total = e["skipped"] + e["scenarios"]
            lines.append(
                f"Skipped: {e['policy']} on {e['skipped']} of {total} scenarios (its observation size does not fit "
                "theirs: a model trained without max_degree fits only scenarios of its own layout)."
            )
    return "\n".join(lines) + "\n"
