"""The benchmark's per-policy table: success with Wilson intervals, bootstrap intervals, costs paired with the NMPC's."""

import numpy as np
import pytest

from formation_apps.bench_report import (
    bootstrap,
    group_table,
    plot_groups,
    plot_tradeoff,
    policy_table,
    table_markdown,
    wilson,
)


def row(policy, scenario, cost, formation, act_ms, success=1.0, family="line", skipped=False):
    if skipped:
        return {"policy": policy, "scenario": scenario, "family": family, "seed": 7, "skipped": True}
    return {
        "policy": policy,
        "scenario": scenario,
        "family": family,
        "seed": 7,
        "skipped": False,
        "return": -cost,
        "formation_error_rms": formation,
        "cross_track_error_rms": formation / 10,
        "success": success,
        "act_ms": act_ms,
    }


def rows():
    out = []
    for k, (c_nmpc, c_fb) in enumerate([(1.0, 2.0), (2.0, 3.0), (4.0, 4.0), (0.5, 2.0)]):
        family = "line" if k < 2 else "circle"
        out.append(row("nmpc", f"s{k}", c_nmpc, 0.02, 5.0 + k, family=family))
        out.append(row("feedback", f"s{k}", c_fb, 0.01, 0.1, success=float(k != 3), family=family))
    out.append(row("ppo-paper-triangle", "s0", 1.0, 0.5, 0.2))
    out.append(row("ppo-paper-triangle", "s1", 0, 0, 0, skipped=True))
    return out


def test_costs_are_divided_by_the_nmpcs_on_the_same_scenario():
    table = {e["policy"]: e for e in policy_table(rows())}
    fb = table["feedback"]
    assert fb["cost_ratio_pairs"] == 4
    assert fb["cost_ratio_median"] == pytest.approx(np.median([2.0, 1.5, 1.0, 4.0]))
    assert fb["cost_ratio_mean"] == pytest.approx(np.mean([2.0, 1.5, 1.0, 4.0]))
    assert fb["cost_ratio_median_lo"] <= fb["cost_ratio_median"] <= fb["cost_ratio_median_hi"]
    assert table["nmpc"]["cost_ratio_median"] == 1.0 and table["nmpc"]["cost_ratio_median_hi"] == 1.0
    ppo = table["ppo-paper-triangle"]
    assert (ppo["episodes"], ppo["skipped"], ppo["cost_ratio_pairs"], ppo["cost_ratio_median"]) == (1, 1, 1, 1.0)
    assert table["nmpc"]["act_ms_mean"] == pytest.approx(6.5) and fb["success"] == 0.75


def test_intervals_are_seeded_and_cover_the_estimate():
    v = np.random.default_rng(1).lognormal(size=40)
    a, b = bootstrap(v, np.random.default_rng(0)), bootstrap(v, np.random.default_rng(0))
    assert a == b and a[1] < a[0] < a[2] and a[0] == pytest.approx(v.mean())
    assert np.isnan(bootstrap(np.array([]), np.random.default_rng(0))[0])
    p, lo, hi = wilson(60, 60)
    assert p == 1.0 and hi == pytest.approx(1.0) and 0.93 < lo < 0.95  # the textbook 95% Wilson bound for 60 of 60
    p, lo, hi = wilson(3, 10)
    assert (round(lo, 3), round(hi, 3)) == (0.108, 0.603)


def test_markdown_names_the_interval_method_and_the_figures_are_written(tmp_path):
    entries = policy_table(rows())
    text = table_markdown(entries, "4 scenarios")
    assert "percentile bootstrap" in text and "Wilson" in text
    assert "| feedback | 4 | 75% [" in text and "ppo-paper-triangle: skipped on 1 episodes" in text
    groups = group_table(rows(), "family")
    assert {(g["family"], g["policy"]) for g in groups} >= {("line", "nmpc"), ("circle", "feedback")}
    for path in (
        plot_tradeoff(entries, tmp_path / "t.png", "t"),
        plot_groups(groups, "family", tmp_path / "g.png", "g"),
    ):
        assert path.stat().st_size > 10_000
