"""Command-line smoke runs with tiny budgets, and the CI script running the README's test command."""

import json
import re
from pathlib import Path

import pytest

from formation_apps.cli import main

ROOT = Path(__file__).resolve().parents[1]


def test_demo_writes_figure_csv_and_json(tmp_path, capsys):
    assert main(["demo", "--steps", "30", "--out", str(tmp_path)]) == 0
    printed = capsys.readouterr().out
    assert "formation_error" in printed and "wrote" in printed
    data = json.loads((tmp_path / "metrics.json").read_text())
    assert data["summary"]["steps"] == 30
    assert (tmp_path / "overview.png").stat().st_size > 10_000
    rows = (tmp_path / "steps.csv").read_text().splitlines()
    assert len(rows) == 1 + 31 * 3  # header, then (reset + 30 steps) x 3 robots


def test_bad_cli_input_is_one_readable_line(tmp_path, capsys):
    assert main(["demo", "--steps", "0", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert (
        err.strip().splitlines()[-1]
        == "formation-env demo: error: argument --steps: expected a positive integer, got '0'"
    )
    assert "Traceback" not in err


def test_ci_runs_the_readme_test_command_verbatim():
    readme = (ROOT / "README.md").read_text()
    commands = re.findall(r"```bash\n(.*?)\n```", readme, flags=re.S)
    test_cmd = next(c for c in commands if "pytest" in c)
    assert test_cmd in (ROOT / ".ci" / "run").read_text()


@pytest.mark.slow
def test_experiment_writes_the_paper_figures_and_metrics(tmp_path, capsys):
    assert main(["experiment", "--duration", "3", "--out", str(tmp_path)]) == 0
    printed = capsys.readouterr().out
    assert "update time per robot" in printed and "~8.4 s" in printed
    for name in (
        "fig5_snapshots.png",
        "fig6_pose_errors.png",
        "fig7_formation_errors.png",
        "fig8_velocities.png",
        "animation.gif",
        "steps.csv",
    ):
        assert (tmp_path / name).stat().st_size > 1000, name
    data = json.loads((tmp_path / "metrics.json").read_text())
    assert data["summary"]["steps"] == 25 and data["summary"]["solve_ms_median"] > 0
    assert set(data["per_robot"]) == {"robot_0", "robot_1", "robot_2"}


def test_experiment_rejects_bad_options(tmp_path, capsys):
    assert main(["experiment", "--duration", "-1", "--out", str(tmp_path)]) == 2
    assert "duration" in capsys.readouterr().err


def test_stability_subcommand(capsys):
    assert main(["stability"]) == 0
    assert "Assumption 4" in capsys.readouterr().out


INTERRUPTED_IMPORT = """
import builtins, sys
real = builtins.__import__

def interrupted(name, *args, **kwargs):  # Ctrl-C while the command line's modules load
    if name == "formation_apps.cli":
        raise KeyboardInterrupt
    return real(name, *args, **kwargs)

builtins.__import__ = interrupted
from formation_apps.entry import main
sys.exit(main(["experiment"]))
"""


def test_ctrl_c_while_the_command_starts_exits_130_without_a_traceback():
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-c", INTERRUPTED_IMPORT], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 130, proc.stderr
    assert "Traceback" not in proc.stderr and "interrupted" in proc.stderr
