"""Trials against careless input (issue 25 items 7 and 10): a second driver on a locked folder, damaged result
parts, malformed command-line values, hints that name a command that exists, and permissions that follow the umask.
"""

from __future__ import annotations

import os
import stat
import sys
from pathlib import Path

import pytest

pytest.importorskip("pyarrow")

from skinoptics.cli import main  # noqa: E402
from skinoptics.errors import SkinOpticsError  # noqa: E402
from skinoptics.trials import load_spec, plan_trial, read_results, run_trial, trial_status, write_report  # noqa: E402
from skinoptics.trials.files import run_lock  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from trial_helpers import deterministic, tiny_raw, tiny_text, write_spec  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def done_run(tmp_path_factory):
    """A finished serial run of 2 patients × 2 devices (2 shards) and its result rows."""
    root = tmp_path_factory.mktemp("done")
    run = root / "run"
    plan_trial(load_spec(write_spec(root, tiny_text(patients=2))), run)
    run_trial(run, engine="serial", progress=False)
    return run, deterministic(read_results(run))


def test_second_driver_on_a_locked_folder_is_refused(tmp_path):
    """While one driver holds the run folder, another is refused with a message naming the holder; nothing runs."""
    run = tmp_path / "run"
    plan_trial(load_spec(write_spec(tmp_path, tiny_text(patients=2))), run)
    with run_lock(run):
        with pytest.raises(SkinOpticsError, match=rf"another `skinoptics trial run` .*pid {os.getpid()}"):
            run_trial(run, engine="serial", progress=False)
    assert trial_status(run)["cases_done"] == 0
    assert run_trial(run, engine="serial", progress=False)["cases_run"] == 4  # the lock is gone with its holder


def test_truncated_part_is_reported_refused_then_recomputed(tmp_path, done_run, capsys):
    """A truncated part: status names it, report and read_results refuse it clearly, run quarantines and redoes it."""
    import shutil

    ref_run, ref = done_run
    run = tmp_path / "run"
    shutil.copytree(ref_run, run)
    part = run / "parts/part-00001.parquet"
    part.write_bytes(part.read_bytes()[: part.stat().st_size // 2])
    st = trial_status(run)
    assert (st["cases_done"], st["complete"], list(st["damaged"])) == (2, False, [1])
    assert "part-00001.parquet" in st["damaged"][1]
    assert main(["trial", "status", str(run)]) == 0
    assert "shard 1 is not done: part-00001.parquet" in capsys.readouterr().out
    for reader in (read_results, write_report):
        with pytest.raises(SkinOpticsError, match=r"part-00001\.parquet.*trial run --run"):
            reader(run)
    with pytest.warns(UserWarning, match="shard 1"):
        rec = run_trial(run, engine="serial", progress=False)
    assert rec["cases_run"] == 2 and len(rec["quarantined"]) == 1
    assert (run / rec["quarantined"][0]).is_file()
    assert deterministic(read_results(run)).equals(ref)


@pytest.mark.parametrize(
    "option, value, allowed",
    [
        ("--workers", "0", "an integer in [1, 256]"),
        ("--workers", "two", "an integer in [1, 256]"),
        ("--resources", "GPU", "NAME=AMOUNT"),
        ("--resources", "GPU=one", "NAME=AMOUNT"),
        ("--resources", "GPU=1,=2", "NAME=AMOUNT"),
    ],
)
def test_malformed_run_options_are_refused_by_name(option, value, allowed, capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        main(["trial", "run", "--run", str(tmp_path / "run"), option, value])
    assert not (tmp_path / "run").exists()
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert option in err and repr(value) in err and allowed in err and "Traceback" not in err


def test_resources_parse():
    from skinoptics.trials.cli import parse_resources

    assert parse_resources("GPU=1, memory=2.5e9") == {"GPU": 1.0, "memory": 2.5e9}


def test_api_refuses_zero_workers(tmp_path):
    with pytest.raises(SkinOpticsError, match=r"'workers'.*\[1, 256\]"):
        run_trial(tmp_path, workers=0)


def test_hints_name_commands_that_exist(tmp_path, capsys):
    """An empty run's report hint resumes with --run (run's argument is the spec); a rejected spec on `trial run`
    does not suggest --force, which `run` does not have."""
    p = write_spec(tmp_path, tiny_text(patients=2))
    run = tmp_path / "run"
    assert main(["trial", "plan", str(p), "--run", str(run)]) == 0
    assert main(["trial", "report", str(run)]) == 2
    err = capsys.readouterr().err
    assert f"skinoptics trial run --run {run}" in err
    other = write_spec(tmp_path, tiny_text(patients=3), "other.toml")
    assert main(["trial", "run", str(other), "--run", str(run), "--quiet", "--engine", "serial"]) == 2
    err = capsys.readouterr().err
    assert "another spec" in err and "pass --force" not in err
    assert f"skinoptics trial run --run {run}" in err and "skinoptics trial plan" in err
    assert trial_status(run)["cases"] == 4


@pytest.mark.parametrize("mask", [0o022, 0o002])
def test_output_folders_follow_the_umask(tmp_path, mask):
    """Run and report folders get the mode `mkdir` would give (not mkdtemp's 0700)."""
    old = os.umask(mask)
    try:
        run = tmp_path / "run"
        plan_trial(load_spec(write_spec(tmp_path, tiny_text(patients=2))), run)
        assert stat.S_IMODE(run.stat().st_mode) == 0o777 & ~mask
        assert stat.S_IMODE((run / "manifest.parquet").stat().st_mode) == 0o666 & ~mask
    finally:
        os.umask(old)


@pytest.mark.parametrize(
    "change, key, allowed",
    [
        (dict(patients=100_000_000), "population.patients", "an integer in [1, 262144]"),
        (dict(sampling="grid", grid_levels=dict(depth_mm=1000, radius_mm=1000)), "population.grid_levels", "262144"),
    ],
)
def test_population_limits_are_checked_at_validation(change, key, allowed):
    """Issue 25 item 8: 1e8 patients (a raw MemoryError in `plan`) and a 1000 × 1000 grid (minutes of planning)
    are refused by the validator, naming the key, the range and the memory estimate."""
    from skinoptics.trials import spec_from_dict
    from skinoptics.trials.spec import SpecError

    raw = tiny_raw()
    raw["population"].update(change)
    if change.get("sampling") == "grid":
        del raw["population"]["patients"]
    with pytest.raises(SpecError) as exc:
        spec_from_dict(raw, "big.toml")
    msg = str(exc.value)
    assert "big.toml" in msg and f"field '{key}'" in msg and allowed in msg and "GiB" in msg


def test_grid_size_counts_without_enumerating():
    from skinoptics.trials import spec_from_dict
    from skinoptics.trials.population import sample_trial_patients

    raw = tiny_raw()
    raw["population"].update(sampling="grid", grid_levels=dict(depth_mm=3, radius_mm=2))
    del raw["population"]["patients"]
    spec = spec_from_dict(raw)
    # 2 phantoms × (junctional: 3 depths × 2 radii + dermal: 3 × 2 × 3 irregularities) = 2 × 24
    assert spec.population["patients"] == 48 == len(sample_trial_patients(spec.population, 48, 0))
