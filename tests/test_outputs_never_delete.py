"""Issue 25 item 1: skinoptics never deletes a folder it did not create (``trial plan --force``, ``sweep --force``,
``trial report``). Each of these tests fails on the code before the marker rule (``--run . --force`` wiped the
working directory, the spec file included)."""

from __future__ import annotations

import json
import os
import stat

import pytest
from trial_helpers import tiny_text, write_spec

from skinoptics.cli import main
from skinoptics.errors import SkinOpticsError
from skinoptics.outputs import MARKER, check_replaceable, is_owned, staged_folder


def _user_folder(tmp_path):
    """A folder of the user's own files: a spec, a note and a sub-folder."""
    d = tmp_path / "work"
    spec = write_spec(d, tiny_text(patients=2, pixels=16, wavelengths=4))
    (d / "notes.txt").write_text("my data")
    (d / "sub").mkdir()
    (d / "sub" / "x.csv").write_text("1,2\n")
    return d, spec


def _snapshot(d):
    return sorted((p.relative_to(d).as_posix(), p.read_bytes() if p.is_file() else b"") for p in d.rglob("*"))


def test_plan_force_refuses_a_folder_of_user_files(tmp_path, capsys):
    d, spec = _user_folder(tmp_path)
    before = _snapshot(d)
    assert main(["trial", "plan", str(spec), "--run", str(d), "--force"]) == 2
    err = capsys.readouterr().err
    assert "will not delete it" in err and "with or without --force" in err
    assert _snapshot(d) == before


def test_plan_run_dot_force_in_the_working_directory_keeps_every_file(tmp_path, monkeypatch, capsys):
    d, spec = _user_folder(tmp_path)
    before = _snapshot(d)
    monkeypatch.chdir(d)
    assert main(["trial", "plan", "spec.toml", "--run", ".", "--force"]) == 2
    assert _snapshot(d) == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".work.plan-")]  # no staging folder left


def test_refusal_without_force_does_not_suggest_force(tmp_path, capsys):
    d, spec = _user_folder(tmp_path)
    assert main(["trial", "plan", str(spec), "--run", str(d)]) == 2
    assert "pass --force" not in capsys.readouterr().err


def test_a_hand_made_trial_json_is_not_proof_of_ownership(tmp_path, capsys):
    d, spec = _user_folder(tmp_path)
    (d / "trial.json").write_text(json.dumps({"spec_hash": "0" * 64}))
    before = _snapshot(d)
    assert main(["trial", "plan", str(spec), "--run", str(d), "--force"]) == 2
    assert "will not delete it" in capsys.readouterr().err
    assert main(["trial", "plan", str(spec), "--run", str(d)]) == 2
    err = capsys.readouterr().err
    assert "remove it yourself" in err and "--force" not in err
    assert _snapshot(d) == before


def test_plan_marks_its_folder_and_force_replaces_only_that(tmp_path):
    specs = tmp_path / "specs"
    a = write_spec(specs, tiny_text(patients=2, pixels=16, wavelengths=4), "a.toml")
    b = write_spec(specs, tiny_text(patients=4, pixels=16, wavelengths=4), "b.toml")
    run = tmp_path / "run"
    assert main(["trial", "plan", str(a), "--run", str(run)]) == 0
    assert is_owned(run) and json.loads((run / MARKER).read_text())["kind"] == "trial-run"
    assert main(["trial", "plan", str(b), "--run", str(run)]) == 2  # another spec, no --force
    assert main(["trial", "plan", str(b), "--run", str(run), "--force"]) == 0
    assert json.loads((run / "trial.json").read_text())["cases"] == 8  # 4 patients × 2 devices
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run", "specs"]  # nothing staged or set aside remains


def test_plan_into_an_empty_folder_is_fine(tmp_path):
    spec = write_spec(tmp_path / "specs", tiny_text(patients=2, pixels=16, wavelengths=4))
    (tmp_path / "empty").mkdir()
    assert main(["trial", "plan", str(spec), "--run", str(tmp_path / "empty")]) == 0
    assert is_owned(tmp_path / "empty")


def test_sweep_force_refuses_a_folder_of_user_files(tmp_path):
    d, _ = _user_folder(tmp_path)
    before = _snapshot(d)
    assert main(["sweep", "--out", str(d), "--force", "--quiet"]) == 2
    assert _snapshot(d) == before


def test_staged_folder_rules(tmp_path):
    f = tmp_path / "a-file"
    f.write_text("x")
    with pytest.raises(SkinOpticsError, match="is not a folder"):
        check_replaceable(f)
    mine = tmp_path / "mine"
    with staged_folder(mine, kind="test") as tmp:
        (tmp / "out.txt").write_text("1")
    assert is_owned(mine)
    with staged_folder(mine, kind="test") as tmp:  # ours: replaced
        (tmp / "out.txt").write_text("2")
    assert (mine / "out.txt").read_text() == "2"
    (mine / MARKER).write_text("not json")  # a damaged marker proves nothing
    with pytest.raises(SkinOpticsError, match="will not delete"):
        with staged_folder(mine, kind="test"):
            pass
    assert (mine / "out.txt").read_text() == "2"
    with pytest.raises(RuntimeError):  # a failure inside leaves the destination as it was, no staging left
        with staged_folder(tmp_path / "new", kind="test"):
            raise RuntimeError("boom")
    assert not (tmp_path / "new").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file", "mine"]


def test_staged_folder_follows_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        with staged_folder(tmp_path / "out", kind="test"):
            pass
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "out").stat().st_mode) == 0o755


def test_plan_force_refuses_a_folder_a_driver_is_running_on(tmp_path):
    """rel-trials' note on issue 25: `plan --force` could move a run folder from under a running driver."""
    from skinoptics.trials.files import RunLockedError, run_lock

    specs = tmp_path / "specs"
    a = write_spec(specs, tiny_text(patients=2, pixels=16, wavelengths=4), "a.toml")
    b = write_spec(specs, tiny_text(patients=4, pixels=16, wavelengths=4), "b.toml")
    run = tmp_path / "run"
    assert main(["trial", "plan", str(a), "--run", str(run)]) == 0
    with run_lock(run):  # a driver holds the folder
        before = _snapshot(run)
        assert main(["trial", "plan", str(b), "--run", str(run), "--force"]) == 2
        assert _snapshot(run) == before
    assert main(["trial", "plan", str(b), "--run", str(run), "--force"]) == 0  # once it is gone, replanning works
    with pytest.raises(RunLockedError):  # and the lock is a real one: a second holder is refused
        with run_lock(run), run_lock(run):
            pass


def test_atomically_written_files_follow_the_umask(tmp_path):
    """Issue 25 item 10: files written through mkstemp (bench and gallery outputs) were 0600 whatever the umask."""
    from skinoptics.experiments.bench.summary import write_text

    old = os.umask(0o022)
    try:
        write_text(tmp_path / "summary.md", "x")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "summary.md").stat().st_mode) == 0o644
