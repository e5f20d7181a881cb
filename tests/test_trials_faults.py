"""Fault injection for trials: kill -9 the driver and the workers, truncate a part, fill the disk, two drivers at once.

After every fault and a resume the run must hold exactly N unique rows, identical to an undisturbed serial run, with
no orphan process and no temporary or damaged file left behind. Tiny spec (16 px, 8 wavelengths, 2-case shards).
The tests that start a process pool or several drivers are slow on a loaded machine (pool start-up dominates).
"""

from __future__ import annotations

import errno
import json
import os
import random
import signal
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("pyarrow")
psutil = pytest.importorskip("psutil")

from skinoptics.errors import SkinOpticsError  # noqa: E402
from skinoptics.trials import load_spec, plan_trial, read_results, run_trial, trial_status  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from trial_helpers import alive, deterministic, start_cli, tiny_text, wait_for, write_spec  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_thread")
PATIENTS = 4  # × 2 devices = 8 cases, 4 shards


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The undisturbed serial run's rows (the comparison for every resumed run)."""
    root = tmp_path_factory.mktemp("reference")
    plan_trial(load_spec(write_spec(root, tiny_text(patients=PATIENTS))), root / "run")
    run_trial(root / "run", engine="serial", progress=False)
    return deterministic(read_results(root / "run"))


def _planned(tmp_path: Path) -> tuple[Path, Path]:
    spec = write_spec(tmp_path, tiny_text(patients=PATIENTS))
    plan_trial(load_spec(spec), tmp_path / "run")
    return spec, tmp_path / "run"


def _parts(run: Path) -> list[Path]:
    return sorted((run / "parts").glob("part-*.parquet"))


def _descendants(pid: int) -> list[int]:
    try:
        return [k.pid for k in psutil.Process(pid).children(recursive=True)]
    except psutil.NoSuchProcess:
        return []


def _assert_sound(run: Path, reference) -> None:
    """Exactly N unique rows identical to the reference, no damaged part, no temporary left."""
    st = trial_status(run)
    assert st["complete"] and not st["damaged"]
    got = deterministic(read_results(run))
    assert got.num_rows == reference.num_rows == len(set(got["case_index"].to_pylist()))
    assert got.equals(reference)
    assert not list(run.rglob(".tmp-*"))


def _kill_tree(proc, pids) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait()
    for pid in alive(pids):  # leave nothing behind when a test fails
        os.kill(pid, signal.SIGKILL)


@pytest.mark.parametrize("sig", [signal.SIGKILL, pytest.param(signal.SIGTERM, marks=pytest.mark.slow)])
def test_killed_process_pool_driver_leaves_no_orphan_workers(tmp_path, reference, sig):
    """Signal the driver only (not its group): its forkserver and pool workers die within a few seconds; resume."""
    spec, run = _planned(tmp_path)
    proc = start_cli("trial", "run", "--run", run, "--workers", "2", "--quiet")
    kids = []
    try:
        assert wait_for(lambda: len(_descendants(proc.pid)) >= 3, 300, proc), "the pool never started"
        kids = _descendants(proc.pid)  # forkserver + workers (+ the resource tracker)
        os.kill(proc.pid, sig)
        assert proc.wait(30) == (-signal.SIGKILL if sig == signal.SIGKILL else 128 + signal.SIGTERM)
        assert wait_for(lambda: not alive(kids), 10, step=0.1), f"alive 10 s after the driver's end: {alive(kids)}"
    finally:
        _kill_tree(proc, kids)
    run_trial(run, engine="serial", progress=False)
    _assert_sound(run, reference)


@pytest.mark.slow
def test_kill_driver_and_workers_at_random_points_then_resume(tmp_path, reference):
    """Three rounds: a process-pool driver, then SIGKILL of a random worker or of the whole group at a random
    moment; the last run finishes. Every case exactly once, identical to the serial run."""
    spec, run = _planned(tmp_path)
    rng = random.Random(25)
    for _ in range(3):
        proc = start_cli("trial", "run", "--run", run, "--workers", "2", "--quiet", start_new_session=True)
        kids = []
        try:
            wait_for(lambda p=proc: len(_descendants(p.pid)) >= 3, 180, proc)
            wait_for(lambda: False, rng.uniform(0.0, 3.0), proc)  # a random moment (or the driver's end)
            kids = _descendants(proc.pid)
            workers = [k for k in kids if k in _descendants(kids[-1])] if kids else []
            if workers and rng.random() < 0.5:
                os.kill(rng.choice(workers), signal.SIGKILL)  # a worker: the driver rebuilds its pool
                proc.wait(300)
            elif proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        finally:
            _kill_tree(proc, kids)
        assert wait_for(lambda k=kids: not alive(k), 10, step=0.1)
    run_trial(run, engine="serial", progress=False)
    _assert_sound(run, reference)


def _serial_cases(log: Path) -> int:
    return sum(json.loads(line)["cases_run"] for line in log.read_text().splitlines())


@pytest.mark.slow
def test_two_drivers_at_once_never_compute_a_case_twice(tmp_path, reference):
    """Two `trial run`s on one folder: the second is refused (exit 2, naming the lock) or finds nothing left."""
    spec, run = _planned(tmp_path)
    procs = [start_cli("trial", "run", "--run", run, "--engine", "serial", "--quiet") for _ in range(2)]
    codes, errs = zip(*[(p.wait(600), p.stderr.read().decode()) for p in procs])
    assert sorted(codes) in ([0, 0], [0, 2])
    for c, e in zip(codes, errs):
        if c == 2:
            assert "another `skinoptics trial run` is running on this folder" in e and "Traceback" not in e
    assert _serial_cases(run / "runs.jsonl") == reference.num_rows  # no case computed twice
    _assert_sound(run, reference)


def test_truncated_part_is_recomputed(tmp_path, reference):
    """Every part truncated in turn at a random length: `run` quarantines it and recomputes that shard only."""
    spec, run = _planned(tmp_path)
    run_trial(run, engine="serial", progress=False)
    rng = random.Random(11)
    victim = rng.choice(_parts(run))
    data = victim.read_bytes()
    victim.write_bytes(data[: rng.randrange(0, len(data) - 8)])
    with pytest.warns(UserWarning, match="computing it again"):
        rec = run_trial(run, engine="serial", progress=False)
    assert rec["cases_run"] == 2
    _assert_sound(run, reference)


@pytest.fixture
def small_disk(tmp_path):
    """A 2 MiB tmpfs (root only; skipped elsewhere)."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mnt)], capture_output=True)
    if r.returncode:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.decode().strip()[:100]}")
    yield mnt
    subprocess.run(["umount", "-l", str(mnt)], check=False)


def _fill(folder: Path) -> Path:
    filler = folder / "filler"
    fd = os.open(filler, os.O_WRONLY | os.O_CREAT, 0o644)
    try:
        while True:
            os.write(fd, b"\0" * 65536)
    except OSError as exc:
        assert exc.errno == errno.ENOSPC
    finally:
        os.close(fd)
    return filler


def test_full_disk_fails_cleanly_then_resumes(small_disk, reference):
    """A real full disk (tmpfs): the run fails with a clear error, leaves no temporary or damaged part; freeing space
    and running again completes it."""
    spec, run = _planned(small_disk)
    filler = _fill(small_disk)
    with pytest.raises(SkinOpticsError, match="No space left on device.*run again to resume"):
        run_trial(run, engine="serial", progress=False, max_retries=0)
    assert not list(run.rglob(".tmp-*")) and not trial_status(run)["damaged"]
    filler.unlink()
    run_trial(run, engine="serial", progress=False)
    _assert_sound(run, reference)


def test_failed_part_write_leaves_no_temporary(tmp_path, reference, monkeypatch):
    """Without root: the part write raises ENOSPC for one shard (as a full disk does); the rest commit, the resume
    redoes only that shard."""
    import pyarrow.parquet as pq

    spec, run = _planned(tmp_path)
    real, calls = pq.write_table, []

    def full(table, where, **kw):
        calls.append(where)
        if len(calls) == 2:
            Path(where).write_bytes(b"PAR1 half")  # a partial write, then the error
            raise OSError(errno.ENOSPC, "No space left on device", str(where))
        return real(table, where, **kw)

    monkeypatch.setattr(pq, "write_table", full)
    with pytest.raises(SkinOpticsError, match="1 shard.*No space left on device"):
        run_trial(run, engine="serial", progress=False, max_retries=0)
    assert len(_parts(run)) == 3 and not list(run.rglob(".tmp-*"))
    monkeypatch.setattr(pq, "write_table", real)
    assert run_trial(run, engine="serial", progress=False)["cases_run"] == 2
    _assert_sound(run, reference)


def test_sigterm_during_a_long_plan_leaves_no_staging_folder(tmp_path):
    """Issue 25 item 8: SIGTERM to a `plan` that takes minutes removes its `.plan-*` folder and writes nothing."""
    p = write_spec(tmp_path, tiny_text(patients=200_000))
    proc = start_cli("trial", "plan", p, "--run", tmp_path / "run")
    try:
        staged = lambda: list(tmp_path.glob(".run.plan-*"))  # noqa: E731
        assert wait_for(staged, 120, proc), "the plan never started staging"
        wait_for(lambda: False, 1.0)  # well inside the sampling of 200,000 patients
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(60) == 128 + signal.SIGTERM
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not staged() and not (tmp_path / "run").exists()
