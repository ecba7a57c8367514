"""Output folders are replaced only when formation-env wrote them (its marker file), and the hidden staging
folders of killed runs are cleaned up by the next run into the same place, never those of a live run."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import formation_apps.experiment
from formation_apps import records
from formation_apps.cli import main
from formation_apps.records import check_output_folder, output_folder

ROOT = Path(__file__).resolve().parents[1]


def siblings(path: Path) -> list[str]:
    """Hidden staging or old copies left beside ``path``."""
    return sorted(p.name for p in path.parent.iterdir() if p.name.startswith(f".{path.name}."))


def user_folder(path: Path) -> dict[str, str]:
    """A folder that merely looks like an output folder: a summary.json beside the user's own work."""
    path.mkdir()
    files = {"summary.json": "{}", "thesis.tex": "x"}
    for name, text in files.items():
        (path / name).write_text(text)
    return files


def contents(folder: Path) -> dict[str, str]:
    return {p.name: p.read_text() for p in folder.iterdir()}


# --- 1. only folders carrying the marker are replaced -------------------------------------------------


def test_cli_refuses_a_lookalike_folder_and_keeps_the_users_files(tmp_path, capsys):
    d = tmp_path / "d"
    before = user_folder(d)
    assert main(["experiment", "--duration", "2", "--no-animation", "--out", str(d)]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and str(d) in err and "remove it or choose another --out" in err, err
    assert contents(d) == before and siblings(d) == []


def test_the_library_refuses_a_lookalike_folder_before_any_work(tmp_path, monkeypatch):
    d = tmp_path / "d"
    before = user_folder(d)
    monkeypatch.setattr(formation_apps.experiment, "_run", lambda *a: pytest.fail("work started on a foreign folder"))
    with pytest.raises(ValueError, match=r"did not write.*marker"):
        formation_apps.experiment.run_experiment(duration=1.2, settle=0.6, out=d, progress=False)
    with pytest.raises(ValueError, match="remove it or choose another --out"):
        check_output_folder(d)
    assert contents(d) == before and siblings(d) == []


@pytest.mark.parametrize(
    "marker",
    ["not json", json.dumps({"package": "someone-else"}), json.dumps(["formation_env"])],
    ids=["garbage", "other-package", "not-a-mapping"],
)
def test_a_folder_with_a_bad_marker_is_refused(tmp_path, marker):
    d = tmp_path / "d"
    before = user_folder(d)
    (d / records.MARKER).write_text(marker)
    with pytest.raises(ValueError, match="did not write"):
        with output_folder(d):
            pytest.fail("the block must not run")
    assert contents(d) == {**before, records.MARKER: marker} and siblings(d) == []


def test_an_empty_existing_folder_is_used(tmp_path):
    d = tmp_path / "d"
    d.mkdir()
    with output_folder(d) as staging:
        (staging / "metrics.json").write_text("new")
    assert sorted(p.name for p in d.iterdir()) == [records.MARKER, "metrics.json"] and siblings(d) == []


def test_every_output_folder_carries_the_marker_and_is_replaced_next_time(tmp_path, capsys):
    d = tmp_path / "d"
    assert main(["experiment", "--duration", "1.2", "--no-animation", "--out", str(d)]) == 0
    first = json.loads((d / records.MARKER).read_text())
    assert first["package"] == "formation_env" and first["writer"] and first["owner"]["pid"] == os.getpid()
    (d / "stale.txt").write_text("from the old set")
    assert main(["experiment", "--duration", "1.2", "--no-animation", "--out", str(d)]) == 0
    assert not (d / "stale.txt").exists() and (d / "metrics.json").is_file() and (d / records.MARKER).is_file()
    assert siblings(d) == []


def test_the_writer_is_recorded(tmp_path):
    with output_folder(tmp_path / "d", writer="formation-env test"):
        pass
    marker = json.loads((tmp_path / "d" / records.MARKER).read_text())
    assert marker["writer"] == "formation-env test" and marker["package"] == "formation_env"


# --- 2. staging folders of dead processes are removed, those of live ones kept ---------------------------


HOLD = """
import sys, time
from formation_apps.records import output_folder
with output_folder(sys.argv[1]) as staging:
    (staging / "metrics.json").write_text("partial")
    print(staging, flush=True)
    time.sleep(120)
"""


def staging_held_by_a_child(out: Path) -> tuple[subprocess.Popen, Path]:
    """A child process inside ``output_folder(out)`` (the real code path), and its staging folder."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    child = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(out)], cwd=ROOT, env=env, stdout=subprocess.PIPE, text=True
    )
    line = child.stdout.readline().strip()
    assert line, "the child did not make its staging folder"
    return child, Path(line)


def test_staging_of_a_killed_run_is_removed_by_the_next_run_and_a_live_ones_kept(tmp_path):
    out = tmp_path / "run"
    child, staging = staging_held_by_a_child(out)
    try:
        assert staging.name.startswith(".run.") and (staging / "metrics.json").is_file()
        with output_folder(out) as mine:  # the child is alive: its staging is left alone
            (mine / "metrics.json").write_text("mine")
        assert staging.is_dir() and siblings(out) == [staging.name]
    finally:
        child.send_signal(signal.SIGKILL)  # kill -9: no cleanup in the child
        child.wait(timeout=30)
        child.stdout.close()
    assert staging.is_dir(), "SIGKILL left the staging folder behind"
    with output_folder(out) as mine:
        (mine / "metrics.json").write_text("again")
    assert siblings(out) == [] and (out / "metrics.json").read_text() == "again"


def test_staging_of_this_live_process_is_kept(tmp_path):
    out = tmp_path / "run"
    outer = output_folder(out)
    staging = outer.__enter__()
    (staging / "metrics.json").write_text("outer")
    with output_folder(out) as inner:  # a second run into the same folder, while the first one writes
        (inner / "metrics.json").write_text("inner")
    assert staging.is_dir() and (staging / "metrics.json").read_text() == "outer"
    outer.__exit__(None, None, None)
    assert (out / "metrics.json").read_text() == "outer" and siblings(out) == []


def fake_staging(out: Path, token: str, owner: dict | None, kind: str = "new") -> Path:
    """A staging folder as another process would have left it, with ``owner`` in its marker (None: no marker)."""
    folder = out.parent / f".{out.name}.{token}.{kind}"
    folder.mkdir(parents=True)
    (folder / "metrics.json").write_text(token)
    if owner is not None:
        (folder / records.MARKER).write_text(json.dumps({"package": "formation_env", "owner": owner}) + "\n")
    return folder


def dead_pid() -> int:
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def test_owner_checks_survive_pid_reuse_and_other_machines(tmp_path):
    out = tmp_path / "run"
    me = records._owner()
    dead = fake_staging(out, "aaaaaaaa", {**me, "pid": dead_pid()})
    elsewhere = fake_staging(out, "bbbbbbbb", {**me, "host": me["host"] + "-elsewhere", "pid": dead_pid()})
    unknown = fake_staging(out, "cccccccc", {"pid": "?"})
    legacy = fake_staging(out, "dddddddd", None)  # an earlier version's, with files: its owner is unknown
    alive = fake_staging(out, "eeeeeeee", me)
    reused = None
    if me["start"] is not None:  # our pid, but another start time: the owner died and its pid was reused
        reused = fake_staging(out, "ffffffff", {**me, "start": me["start"] + 1})
    with output_folder(out):
        pass
    assert not dead.exists() and (reused is None or not reused.exists())
    assert elsewhere.is_dir() and unknown.is_dir() and legacy.is_dir() and alive.is_dir()


def test_empty_leftovers_without_an_owner_are_removed_once_old(tmp_path):
    out = tmp_path / "run"
    probe = out.parent / f".{out.name}.abcd_123.probe"  # check_output_folder killed between mkdir and rmdir
    young = out.parent / f".{out.name}.abcd_124.new"  # made just now: its owner may be about to mark it
    old = out.parent / f".{out.name}.abcd_125.new"  # killed before its marker was written
    for folder in (probe, young, old):
        folder.mkdir(parents=True)
    hour_ago = time.time() - 2 * records.STALE_AFTER_S
    os.utime(probe, (hour_ago, hour_ago))
    os.utime(old, (hour_ago, hour_ago))
    with output_folder(out):
        pass
    assert siblings(out) == [young.name]


def test_a_swap_killed_midway_is_rolled_back(tmp_path):
    out = tmp_path / "run"
    with output_folder(out) as staging:
        (staging / "metrics.json").write_text("old set")
    # Killed between the two renames of the swap: the old set beside its new staging, the target gone.
    new = fake_staging(out, "abcdefgh", {**records._owner(), "pid": dead_pid()})
    os.rename(out, out.parent / f".{out.name}.abcdefgh.old")
    with output_folder(out) as staging:
        assert (out / "metrics.json").read_text() == "old set"  # restored, as if the run had never swapped
        (staging / "metrics.json").write_text("new set")
    assert not new.exists() and siblings(out) == [] and (out / "metrics.json").read_text() == "new set"


def test_an_old_copy_left_after_the_swap_is_removed(tmp_path):
    out = tmp_path / "run"
    with output_folder(out) as staging:
        (staging / "metrics.json").write_text("set")
    left = fake_staging(out, "abcdefgh", None, kind="old")  # killed while removing the replaced set
    with output_folder(out):
        pass
    assert not left.exists() and siblings(out) == []


def test_another_outputs_staging_is_not_taken_for_this_ones(tmp_path):
    out = tmp_path / "run"
    other = fake_staging(tmp_path / "run.x", "abcdefgh", None, kind="old")  # .run.x.abcdefgh.old
    with output_folder(out):
        pass
    assert other.is_dir() and not (tmp_path / "run.x").exists()


SIDE_BY_SIDE = """
import sys, time
from pathlib import Path
from formation_apps.records import output_folder

parent, k, start = Path(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
while time.time() < start:  # every process reaches the missing parent at once
    pass
with output_folder(parent / "runs" / f"run{k}") as staging:
    (staging / "done").write_text(str(k))
"""


def test_runs_started_side_by_side_into_a_missing_parent_all_land(tmp_path):
    """Runs started at once (a sweep, or training seeds launched together) share the missing parent folder."""
    for round_ in range(3):
        parent = tmp_path / f"round{round_}"
        parent.mkdir()
        start = time.time() + 1.0
        procs = [
            subprocess.Popen([sys.executable, "-c", SIDE_BY_SIDE, str(parent), str(k), str(start)], cwd=ROOT)
            for k in range(6)
        ]
        assert [p.wait(timeout=60) for p in procs] == [0] * 6
        assert sorted(p.name for p in (parent / "runs").iterdir()) == [f"run{k}" for k in range(6)]
