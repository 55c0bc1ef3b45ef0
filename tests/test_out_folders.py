"""One writer per output folder, and only into folders ffarm made (``ffarm.files.claim_folder``):
``ffarm score``, ``seeds``, ``tune`` and ``train`` lock their ``--out`` (a second run is refused
naming the holder); score, seeds and tune refuse a non-empty folder they did not make unless
``--overwrite``, which removes only their own files; a folder they made (or an earlier ffarm's,
such as the shipped ``baselines/leaderboard``) is resumed."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ffarm import cli
from ffarm.files import LOCK_FILE, MARKER_FILE, FolderError, claim_folder, lock_folder

ROOT = Path(__file__).resolve().parents[1]
SCORE = [
    "score",
    "--no-progress",
    "--no-plots",
    "--workers",
    "1",
    "--policies",
    "zero",
    "--scenarios",
    "uncertain",
    "--seeds",
    "0-1",
    "--duration",
    "1",
]


def test_a_second_score_on_a_folder_being_written_is_refused_naming_the_first(tmp_path):
    """The issue's race: two runs on one --out both exited 0 and results.json held only the last one's policies."""
    out = tmp_path / "o"
    first = subprocess.Popen(
        [sys.executable, "-m", "ffarm", *SCORE[:-1], "600", "--out", str(out)],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 120
        while not (out / LOCK_FILE).is_file() or not (out / LOCK_FILE).read_text():
            assert first.poll() is None and time.monotonic() < deadline
            time.sleep(0.1)
        second = subprocess.run(
            [sys.executable, "-m", "ffarm", *SCORE, "--policies", "dsc", "--out", str(out)],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert second.returncode == 2
        assert f"ffarm score (process {first.pid} on " in second.stderr and "is writing to this folder" in second.stderr
        assert second.stderr.count("\n") == 1 and "Traceback" not in second.stderr
    finally:
        first.kill()
        first.wait()
    assert not (out / "results.json").exists()  # the second wrote nothing


def test_a_score_into_a_folder_it_did_not_make_is_refused_and_overwrite_keeps_the_users_files(tmp_path, capsys):
    out = tmp_path / "project"
    out.mkdir()
    (out / "README.md").write_text("my project\n")
    assert cli.main([*SCORE, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"--out {out} is not empty (README.md) and ffarm score did not make it" in err and "--overwrite" in err
    assert sorted(p.name for p in out.iterdir()) == [LOCK_FILE, "README.md"]  # nothing written (the lock is hidden)
    assert cli.main([*SCORE, "--out", str(out), "--overwrite"]) == 0
    assert (out / "README.md").read_text() == "my project\n" and (out / "results.json").is_file()
    assert "kept README.md (not written by ffarm score)" in capsys.readouterr().err
    # Now ffarm score made it: a rerun resumes it, without --overwrite.
    assert cli.main([*SCORE, "--out", str(out)]) == 0
    assert "resuming: 4 of 4 episodes already done" in capsys.readouterr().err  # zero and its dsc reference, 2 seeds


def test_overwrite_starts_a_folder_afresh_removing_only_what_score_wrote(tmp_path, capsys):
    out = tmp_path / "o"
    assert cli.main([*SCORE, "--out", str(out)]) == 0
    (out / "notes.txt").write_text("mine\n")
    capsys.readouterr()
    assert cli.main([*SCORE, "--out", str(out), "--overwrite"]) == 0
    err = capsys.readouterr().err
    assert "resuming" not in err and "removed episodes, results.json, results.csv, leaderboard.md" in err
    assert (out / "notes.txt").read_text() == "mine\n"


def test_the_shipped_leaderboard_folder_and_an_earlier_ffarms_folders_are_resumed(tmp_path, capsys):
    """``ffarm score --out baselines/leaderboard`` (make score regenerates it) must keep working: a folder
    that an ffarm without markers made (its results.json) is adopted, not refused."""
    assert json.loads((ROOT / "baselines/leaderboard" / MARKER_FILE).read_text()) == {"made_by": "ffarm score"}
    out = tmp_path / "leaderboard"
    shutil.copytree(
        ROOT / "baselines/leaderboard", out, ignore=shutil.ignore_patterns("episodes", MARKER_FILE, LOCK_FILE)
    )
    assert cli.main([*SCORE, "--out", str(out)]) == 0
    assert json.loads((out / MARKER_FILE).read_text()) == {"made_by": "ffarm score"}
    tune = tmp_path / "tune"  # an earlier ffarm tune's folder: its study.db
    tune.mkdir()
    (tune / "study.db").write_bytes(b"")
    (tune / "README.md").write_text("tuned\n")
    with claim_folder(tune, "ffarm tune", ("study.db",), legacy=lambda o: (o / "study.db").is_file()):
        pass


def test_a_folder_made_by_another_command_is_refused(tmp_path):
    with claim_folder(tmp_path / "t", "ffarm tune", ()):
        pass
    with (
        pytest.raises(FolderError, match="was made by ffarm tune, not ffarm score"),
        claim_folder(tmp_path / "t", "ffarm score", ()),
    ):
        pass


def test_tune_never_replaces_a_projects_readme_and_policy(tmp_path, capsys):
    """The issue: ``ffarm tune ... --out .`` in a project replaced its README.md and policy.toml."""
    out = tmp_path / "project"
    out.mkdir()
    (out / "README.md").write_text("my project\n")
    (out / "policy.toml").write_text('loader = "x:y"\n')
    args = [
        "tune",
        "computed-torque",
        "--trials",
        "1",
        "--seeds",
        "10000-10001",
        "--validation-seeds",
        "20000",
        "--duration",
        "1",
        "--out",
        str(out),
        "--no-progress",
        "--no-plots",
    ]
    assert cli.main(args) == 2
    assert "is not empty (README.md, policy.toml) and ffarm tune did not make it" in capsys.readouterr().err
    assert (out / "README.md").read_text() == "my project\n" and (out / "policy.toml").read_text() == 'loader = "x:y"\n'
    assert sorted(p.name for p in out.iterdir()) == [LOCK_FILE, "README.md", "policy.toml"]


@pytest.mark.parametrize("command", ["score", "seeds", "tune", "train", "train-sweep"])
def test_every_command_refuses_a_folder_another_run_holds(tmp_path, capsys, command):
    out = tmp_path / "o"
    sweep = tmp_path / "sweep"
    for seed in (0, 1):  # two finished runs, enough for ffarm seeds to get to its --out
        (sweep / f"seed-{seed}").mkdir(parents=True)
        (sweep / f"seed-{seed}" / "policy.toml").write_text("")
        (sweep / f"seed-{seed}" / "metadata.json").write_text('{"status": "finished"}')
    argv = {
        "score": SCORE,
        "seeds": ["seeds", str(sweep), "--select", "uncertain", "--scenarios", "uncertain", "--seeds", "0"],
        "tune": [
            "tune",
            "computed-torque",
            "--trials",
            "1",
            "--seeds",
            "10000",
            "--validation-seeds",
            "20000",
            "--duration",
            "1",
        ],
        "train": ["train", "--timesteps", "64", "--no-progress"],
        "train-sweep": ["train", "--seeds", "0-1", "--timesteps", "64", "--no-progress"],
    }[command]
    with lock_folder(out, "ffarm xyz"):
        assert cli.main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"--out {out}: ffarm xyz (process {os.getpid()} on " in err and "is writing to this folder" in err
    assert sorted(p.name for p in out.iterdir()) == [LOCK_FILE]


def test_an_unwritable_out_is_one_line_naming_it(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert cli.main([*SCORE, "--out", str(blocker / "sub")]) == 2
    err = capsys.readouterr().err
    assert f"error: --out {blocker / 'sub'} cannot be written: Not a directory\n" in err and "Traceback" not in err


def test_reproduce_refuses_a_folder_it_did_not_make_and_knows_the_shipped_one(tmp_path, capsys):
    (tmp_path / "README.md").write_text("mine\n")
    assert cli.main(["reproduce", "--out", str(tmp_path), "--duration", "1", "--no-progress"]) == 2
    assert f"--out {tmp_path} is not empty (README.md) and ffarm reproduce did not make it" in capsys.readouterr().err
    assert json.loads((ROOT / "docs/reproduce" / MARKER_FILE).read_text()) == {"made_by": "ffarm reproduce"}  # its own
