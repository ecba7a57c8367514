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


def test_every_option_is_a_documented_field_of_its_commands_frozen_dataclass():
    """The parser is made from the dataclasses: each option is one field, with its help text."""
    import argparse
    import dataclasses

    from formation_apps.cli import COMMANDS, build_parser

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    for name, (cls, _, _) in COMMANDS.items():
        assert cls.__dataclass_params__.frozen, name
        options = {a.dest: a for a in sub.choices[name]._actions if a.dest != "help"}
        cli_fields = [f for f in dataclasses.fields(cls) if f.metadata.get("cli", True)]
        assert sorted(options) == sorted(f.name for f in cli_fields), name
        assert all(options[f.name].help for f in cli_fields), name


def test_the_dataclasses_check_their_fields_naming_them():
    import dataclasses

    from formation_apps.arguments import FieldError
    from formation_apps.bench import BenchArgs
    from formation_apps.experiment import ExperimentArgs
    from formation_apps.sweep import SweepArgs

    for make, field, expected in [
        (lambda: BenchArgs(seeds=0), "seeds", "seeds: expected a positive integer, got 0"),
        (lambda: BenchArgs(scenarios=["nowhere"]), "scenarios", "scenarios: expected one of"),
        (lambda: ExperimentArgs(duration=float("inf")), "duration", "duration: expected a finite number"),
        (lambda: ExperimentArgs(duration=2.0, settle=3.0), "settle", "settle: expected less than the episode's 2 s"),
        (lambda: SweepArgs(algos=[]), "algos", "algos: expected a list of one or more values"),
        (lambda: SweepArgs(algos=["bc"], seeds=[True]), "seeds", "seeds: expected an integer >= 0, got True"),
    ]:
        with pytest.raises(FieldError) as info:
            make()
        assert info.value.field == field and str(info.value).startswith(expected), str(info.value)
    args = ExperimentArgs(duration=4.0, out="runs/x")
    assert args.out == Path("runs/x") and args.resolved().settle == 2.0  # half of a short episode
    with pytest.raises(dataclasses.FrozenInstanceError):
        args.seed = 1
