"""formation-env curves: learning curves over seeds, mean success and IQM cost against the NMPC, with intervals."""

import csv
import shutil

import pytest

pytest.importorskip("rliable")
pytest.importorskip("stable_baselines3")

from formation_apps.cli import main  # noqa: E402
from formation_apps.curves import FIELDS, CurveArgs, aggregate, curves, label_of  # noqa: E402
from formation_apps.train import TrainArgs, train  # noqa: E402
from tests.test_train import TINY_SUITE  # noqa: E402

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    overrides = {**TINY_SUITE["ppo"], "curve_freq": 1400, "total_timesteps": 2800}
    return [
        train(TrainArgs(algo="ppo", suite="train", seed=s, out=out, overrides=overrides, progress=False))
        for s in (0, 1)
    ]


def test_two_seeds_make_one_curve_with_intervals_around_the_estimates(runs, tmp_path):
    assert [label_of(r) for r in runs] == ["ppo-suite", "ppo-suite"]
    out = curves(CurveArgs(runs=runs, out=tmp_path / "curves", workers=1))
    with (out / "curves.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == FIELDS and [int(r["point"]) for r in rows] == list(range(len(rows))) and len(rows) >= 3
    for r in rows:
        assert r["label"] == "ppo-suite" and r["runs"] == "2"
        assert float(r["success_lo"]) <= float(r["success"]) <= float(r["success_hi"])
        assert float(r["cost_ratio_lo"]) <= float(r["cost_ratio_iqm"]) <= float(r["cost_ratio_hi"])
        assert float(r["cost_ratio_iqm"]) > 0
    with (out / "nmpc.csv").open() as f:
        assert len(list(csv.DictReader(f))) == 6  # one validation scenario per team size
    assert (out / "curves.png").stat().st_size > 10_000


def test_the_nmpc_against_itself_costs_one():
    rows = [
        {
            "steps": 0.0,
            "wall_s": 0.0,
            "cpu_s": 0.0,
            "scenario": n,
            "return": -r,
            "success": 1.0,
            "formation_error_rms": 0.01,
        }
        for n, r in (("a", 0.002), ("b", 0.004))
    ]
    ref = {"a": {"return": -0.002}, "b": {"return": -0.004}}
    (row,) = aggregate({"nmpc": [rows, rows]}, ref, reps=200)
    assert row["cost_ratio_iqm"] == pytest.approx(1.0) and row["success"] == 1.0
    doubled = [{**r, "return": 2 * r["return"]} for r in rows]
    (row,) = aggregate({"twice": [doubled, doubled]}, ref, reps=200)
    assert row["cost_ratio_iqm"] == pytest.approx(2.0)


def test_bad_runs_are_refused_naming_the_file(runs, tmp_path):
    bare = tmp_path / "bare-s0"
    bare.mkdir()
    assert main(["curves", str(bare), "--out", str(tmp_path / "c")]) == 2
    other = tmp_path / "ppo-suite-s7"
    shutil.copytree(runs[0], other)
    lines = (other / "curve.csv").read_text().splitlines()
    (other / "curve.csv").write_text("\n".join(lines[:-6]) + "\n")  # the last point lost
    with pytest.raises(ValueError, match="evaluated at different steps"):
        curves(CurveArgs(runs=[runs[0], other], out=tmp_path / "c", workers=1))
    assert not (tmp_path / "c").exists()
