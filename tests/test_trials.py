"""Trials: spec validation, deterministic manifests, engines, resume after a killed driver or worker, report.

Reference values are independent of the trial code: the per-case seed is recomputed with hashlib here, and the
sweep trial is checked against :func:`skinoptics.experiments.sweep.run_sweep`.
"""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pa = pytest.importorskip("pyarrow")
import pyarrow.parquet as pq  # noqa: E402

from skinoptics.errors import SkinOpticsError  # noqa: E402
from skinoptics.trials import load_spec, plan_trial, read_results, run_trial, spec_from_dict, trial_status  # noqa: E402
from skinoptics.trials.spec import SpecError  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from trial_helpers import deterministic, tiny_raw, tiny_text, write_spec  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def serial_run(tmp_path_factory):
    """The reference: the tiny trial run serially in this process."""
    root = tmp_path_factory.mktemp("serial")
    spec = load_spec(write_spec(root, tiny_text(patients=6)))
    plan_trial(spec, root / "run")
    run_trial(root / "run", engine="serial", progress=False)
    return root / "run", deterministic(read_results(root / "run"))


# ----------------------------------------------------------------------------------------------- manifest
def test_manifest_is_deterministic_and_seeds_are_hashes(tmp_path):
    p = write_spec(tmp_path, tiny_text())
    a = plan_trial(load_spec(p), tmp_path / "a")
    plan_trial(load_spec(p), tmp_path / "b")
    assert a["cases"] == 8 and a["shards"] == 4
    ta, tb = pq.read_table(tmp_path / "a/manifest.parquet"), pq.read_table(tmp_path / "b/manifest.parquet")
    assert ta.equals(tb)
    assert (tmp_path / "a/manifest.parquet").read_bytes() == (tmp_path / "b/manifest.parquet").read_bytes()
    rows = ta.to_pylist()
    assert len({r["case_id"] for r in rows}) == len(rows) == 8
    for r in rows:  # seed = BLAKE2b-64(trial seed : "case" : case id) >> 1, recomputed independently
        h = hashlib.blake2b(f"7:case:{r['case_id']}".encode(), digest_size=8).digest()
        assert r["seed"] == int.from_bytes(h, "little") >> 1
    assert {r["device"] for r in rows} == {"polarised", "raw"}
    assert all(r["spec_hash"] == a["spec_hash"] for r in rows)
    # another trial seed changes the patients and the seeds
    raw = tiny_raw()
    raw["trial"]["seed"] = 8
    other = plan_trial(spec_from_dict(raw, "x.toml"), tmp_path / "c")
    tc = pq.read_table(tmp_path / "c/manifest.parquet")
    assert other["spec_hash"] != a["spec_hash"]
    assert tc["seed"].to_pylist() != ta["seed"].to_pylist()
    assert tc["lesion_depth_mm"].to_pylist() != ta["lesion_depth_mm"].to_pylist()


@pytest.mark.parametrize(
    "sampling, expect", [("random", 5), ("sobol", 5), ("grid", 2 * (3 * 3 + 3 * 3 * 3)), ("table", 2)]
)
def test_sampling_modes(sampling, expect):
    raw = tiny_raw(patients=5)
    raw["population"]["sampling"] = sampling
    if sampling == "grid":
        del raw["population"]["patients"]
    if sampling == "table":
        del raw["population"]["patients"]
        raw["population"]["cases"] = [
            dict(phantom="fitzpatrick-ii", lesion="junctional", depth_mm=0.03),
            dict(phantom="fitzpatrick-v", lesion="dermal", radius_mm=1.6),
        ]
    spec = spec_from_dict(raw, "s.toml")
    from skinoptics.trials.population import sample_trial_patients

    rows = sample_trial_patients(spec.population, spec.population["patients"], 1)
    assert len(rows) == expect
    for r in rows:
        les = spec.population["lesions"][r["lesion_type"]]
        assert les["depth_mm"][0] <= r["lesion_depth_mm"] <= les["depth_mm"][1]
        assert les["radius_mm"][0] <= r["lesion_radius_mm"] <= les["radius_mm"][1]
    if sampling == "table":
        assert rows[0]["lesion_depth_mm"] == 0.03 and rows[1]["lesion_radius_mm"] == 1.6
    if sampling == "grid":
        assert {r["lesion_depth_mm"] for r in rows if r["lesion_type"] == "junctional"} == {0.02, 0.05, 0.08}


# ----------------------------------------------------------------------------------------------- bad specs
def _bad(raw_edit):
    raw = tiny_raw()
    raw_edit(raw)
    return raw


BAD = {
    "unknown top key": (lambda r: r.update(extra={}), "field 'extra'"),
    "unknown device key": (lambda r: r["devices"][0].update(lens="x"), "devices[0].lens"),
    "unknown lesion key": (
        lambda r: r["population"]["lesions"]["dermal"].update(colour="blue"),
        "population.lesions.dermal.colour",
    ),
    "missing phantom": (
        lambda r: r["population"]["mix"].update({"fitzpatrick-vii": 1}),
        "population.mix.fitzpatrick-vii",
    ),
    "missing phantom file": (lambda r: r["population"]["mix"].update({"nothere.toml": 1}), "population.mix.nothere"),
    "impossible depth range": (
        lambda r: r["population"]["lesions"]["junctional"].update(depth_mm=[0.08, 0.02]),
        "population.lesions.junctional.depth_mm",
    ),
    "radius outside the field": (
        lambda r: r["population"]["lesions"]["dermal"].update(radius_mm=[1.0, 6.0]),
        "population.lesions.dermal.radius_mm",
    ),
    "negative exposure": (lambda r: r["devices"][1].update(exposure=-1.0), "devices[1].exposure"),
    "unknown illuminant": (lambda r: r["devices"][0].update(illuminant="LED-Z9"), "devices[0]"),
    "unknown jitter alias": (lambda r: r["population"]["jitter"].update(tan=[1, 2]), "population.jitter.tan"),
    "escaping parts folder": (lambda r: r.update(outputs=dict(parts="../elsewhere")), "outputs.parts"),
    "absolute images folder": (lambda r: r.update(outputs=dict(images_dir="/tmp/x")), "outputs.images_dir"),
    "python callable": (lambda r: r["population"].update(sampler="mymodule:sample"), "population.sampler"),
    "reference-only solver": (lambda r: r.setdefault("imaging", {}).update(method="adding-doubling"), "imaging.method"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_spec_names_file_and_key(tmp_path, case):
    edit, key = BAD[case]
    path = tmp_path / f"{case.replace(' ', '_')}.toml"
    with pytest.raises(SpecError) as info:
        spec_from_dict(_bad(edit), str(path), base_dir=tmp_path)
    assert str(path) in str(info.value)
    assert key in str(info.value), str(info.value)


def test_bad_spec_through_the_cli_writes_nothing(tmp_path, capsys):
    from skinoptics.cli import main

    bad = tiny_text().replace('shape = "disk"', 'shape = "disk"\ncolour = "blue"')
    p = write_spec(tmp_path, bad, "bad.toml")
    run = tmp_path / "never"
    assert main(["trial", "plan", str(p), "--run", str(run)]) == 2
    err = capsys.readouterr().err
    assert str(p) in err and "population.lesions.junctional.colour" in err
    assert not run.exists()
    assert [q.name for q in tmp_path.iterdir()] == ["bad.toml"]


# ----------------------------------------------------------------------------------------------- engines
def test_serial_run_rows_and_outputs_inside_run(serial_run):
    run, table = serial_run
    assert table.num_rows == 12 and len(set(table["case_id"].to_pylist())) == 12
    assert set(table["status"].to_pylist()) == {"ok"}
    de = np.array(table["de00_lesion"].to_pylist())
    assert np.isfinite(de).all() and (de >= 0).all()
    status = trial_status(run)
    assert status["complete"] and status["shards_done"] == 6
    root = run.resolve()
    for dirpath, _, files in os.walk(root):
        for f in files:
            assert root in (Path(dirpath) / f).resolve().parents
    assert not list(root.rglob(".tmp-*"))


def test_process_pool_matches_serial_and_survives_a_killed_worker(tmp_path, serial_run):
    """2 spawned workers; one is SIGKILLed mid-run: the pool is rebuilt, every case lands once, rows identical."""
    import threading

    psutil = pytest.importorskip("psutil")
    _, ref = serial_run
    spec = load_spec(write_spec(tmp_path, tiny_text(patients=6)))
    plan_trial(spec, tmp_path / "run")
    killed = []

    def killer():
        for _ in range(3000):
            servers = [c for c in psutil.Process().children() if "forkserver" in " ".join(c.cmdline())]
            workers = [w for srv in servers for w in srv.children()]  # pool workers fork from the forkserver
            if workers and any((tmp_path / "run/parts").glob("part-*.parquet")):
                os.kill(workers[0].pid, signal.SIGKILL)
                killed.append(workers[0].pid)
                return
            time.sleep(0.01)

    t = threading.Thread(target=killer)
    t.start()
    try:
        rec = run_trial(tmp_path / "run", engine="process", workers=2, progress=False)
    finally:
        t.join()
    assert killed, "no worker was killed"
    got = deterministic(read_results(tmp_path / "run"))
    assert rec["cases_done"] == 12
    assert got.num_rows == 12 and len(set(got["case_id"].to_pylist())) == 12
    assert got.equals(ref)


def test_killed_driver_then_resume(tmp_path, serial_run):
    """SIGKILL the driver (and its workers) after the first shard, resume: N unique rows, identical to serial."""
    _, ref = serial_run
    p = write_spec(tmp_path, tiny_text(patients=6))
    run = tmp_path / "run"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cli = "import sys; from skinoptics.cli import main; sys.exit(main(sys.argv[1:]))"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-c",
            cli,
            "--threads",
            "1",
            "trial",
            "run",
            str(p),
            "--run",
            str(run),
            "--engine",
            "serial",
            "--quiet",
        ],
        env=env,
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    deadline = time.time() + 60
    while time.time() < deadline and not list((run / "parts").glob("part-*.parquet")):
        if proc.poll() is not None:
            break
        time.sleep(0.005)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done_at_kill = len(list((run / "parts").glob("part-*.parquet")))
    assert 1 <= done_at_kill < 6, f"kill landed at {done_at_kill} of 6 shards"
    assert not trial_status(run)["complete"]
    rec = run_trial(run, engine="serial", progress=False)
    assert rec["cases_run"] == 12 - 2 * done_at_kill  # the committed shards were skipped
    got = deterministic(read_results(run))
    assert got.num_rows == 12 and len(set(got["case_index"].to_pylist())) == 12
    assert got.equals(ref)
    assert run_trial(run, engine="serial", progress=False)["cases_run"] == 0  # nothing twice


def test_case_error_goes_in_the_status_column(tmp_path, monkeypatch):
    import skinoptics.trials.cases as cases

    real = cases.render_case

    def flaky(case, ctx):
        if case["case_id"] == "p000001-raw":
            raise RuntimeError("simulated solver failure")
        return real(case, ctx)

    monkeypatch.setattr(cases, "render_case", flaky)
    plan_trial(load_spec(write_spec(tmp_path, tiny_text(patients=2))), tmp_path / "run")
    run_trial(tmp_path / "run", engine="serial", progress=False)
    t = read_results(tmp_path / "run")
    status = dict(zip(t["case_id"].to_pylist(), t["status"].to_pylist()))
    assert status["p000001-raw"].startswith("error: RuntimeError: simulated solver failure")
    assert sum(s == "ok" for s in status.values()) == 3
    assert np.isnan(t.filter(pa.compute.equal(t["case_id"], "p000001-raw"))["de00_lesion"][0].as_py())
    assert trial_status(tmp_path / "run")["errors"] == 1


def test_report_files(serial_run, tmp_path):
    from skinoptics.trials import write_report

    run, _ = serial_run
    r = write_report(run)
    folder = Path(r["folder"])
    assert folder.parent == run.resolve()
    for f in (
        "summary.md",
        "metrics_by_device.png",
        "by_skin_type.png",
        "by_lesion_type.png",
        "contact_sheet.png",
        "best_device.json",
        "results.csv",
    ):
        assert (folder / f).is_file(), f
    md = (folder / "summary.md").read_text()
    assert "Best device per subgroup" in md and "fitzpatrick-v" in md
    best = {(b["grouping"], b["group"]): b for b in r["best"]}
    b = best[("all", "all")]
    lo, hi = b["ci"][b["best"]]
    assert lo <= b["mean"][b["best"]] <= hi and b["patients"] == 6


def test_report_of_a_run_whose_cases_all_failed_says_so(tmp_path, monkeypatch):
    import skinoptics.trials.cases as cases
    from skinoptics.errors import SkinOpticsError
    from skinoptics.trials import write_report

    def broken(case, ctx):
        raise RuntimeError("simulated solver failure")

    monkeypatch.setattr(cases, "render_case", broken)
    plan_trial(load_spec(write_spec(tmp_path, tiny_text(patients=2))), tmp_path / "run")
    run_trial(tmp_path / "run", engine="serial", progress=False)
    with pytest.raises(SkinOpticsError, match="every one of the 4 finished cases failed.*simulated solver failure"):
        write_report(tmp_path / "run")
    assert not (tmp_path / "run" / "report").exists()


def test_best_device_bootstrap_on_known_data():
    """Device B is better by 1.0 on every patient: it wins with P(best) = 1 and a gap CI of exactly [1, 1]."""
    from skinoptics.trials.report import best_device_table

    rng = np.random.default_rng(0)
    base = rng.normal(5, 2, 40)
    pats = np.repeat([f"p{i}" for i in range(40)], 2)
    devs = np.tile(["A", "B"], 40)
    vals = np.stack([base + 1.0, base], 1).ravel()
    rows = best_device_table(pats, devs, vals, {"all": np.array(["all"] * 80)}, ["A", "B"], n_boot=300, seed=1)
    r = rows[0]
    assert r["best"] == "B" and r["p_best"] == 1.0
    assert r["gap"] == pytest.approx(1.0) and r["gap_ci"] == pytest.approx([1.0, 1.0])
    assert r["mean"]["B"] == pytest.approx(base.mean())


def test_sweep_trial_reproduces_sweep(tmp_path):
    """models/trials/vct-derma-sweep.toml gives run_sweep's numbers at two depths of both models."""
    import tomllib

    from skinoptics.experiments.sweep import SweepConfig, run_sweep
    from skinoptics.trials.spec import builtin_spec_path

    depths = (0.0258, 0.2058)
    raw = tomllib.loads(builtin_spec_path("vct-derma-sweep").read_text())
    raw["population"]["lesions"]["sweep"]["depth_mm"] = list(depths)
    raw["population"]["grid_levels"]["depth_mm"] = 2
    raw["imaging"]["pixels"] = 64
    spec = spec_from_dict(raw, "sweep-test.toml")
    plan_trial(spec, tmp_path / "run")
    run_trial(tmp_path / "run", engine="serial", progress=False)
    t = read_results(tmp_path / "run").to_pylist()
    res = run_sweep(tmp_path / "sweep", SweepConfig(depths_mm=depths, pixels=64), progress=False)
    assert len(t) == len(res["rows"]) == 4
    for row in res["rows"]:
        mine = [
            r for r in t if r["phantom"] == row["model"] and abs(r["lesion_depth_mm"] * 1000 - row["depth_um"]) < 1e-6
        ]
        assert len(mine) == 1, row["model"]
        m = mine[0]
        assert m["mean_grey"] == pytest.approx(row["mean_grey"], abs=1e-9)
        assert m["contrast"] == pytest.approx(row["contrast"], abs=1e-12)
        assert m["lesion_L"] == pytest.approx(row["lesion_L"], abs=1e-9)
        assert m["de00_lesion_skin"] == pytest.approx(row["delta_e00_lesion_skin"], abs=1e-9)


def test_builtin_specs_validate():
    from skinoptics.trials.spec import list_specs

    assert {"demo", "vct-derma-sweep"} <= set(list_specs())
    demo = load_spec("demo")
    assert len(demo.devices) == 3 and len(demo.population["mix"]) == 6
    sweep = load_spec("vct-derma-sweep")
    assert sweep.population["patients"] == 28


def test_every_image_solver_of_the_registry_is_a_valid_method():
    """The spec's method choices are the solver registry's image solvers (one place to add a solver)."""
    from skinoptics.solvers import image_solvers

    for method in image_solvers():
        raw = tiny_raw()
        raw.setdefault("imaging", {})["method"] = method
        assert spec_from_dict(raw).data["imaging"]["method"] == method


def test_plan_refuses_another_spec_in_the_same_folder(tmp_path):
    p = write_spec(tmp_path, tiny_text())
    plan_trial(load_spec(p), tmp_path / "run")
    raw = tiny_raw()
    raw["trial"]["seed"] = 99
    with pytest.raises(SkinOpticsError, match="another spec"):
        plan_trial(spec_from_dict(raw, "other.toml"), tmp_path / "run")


def test_cli_plan_run_status_report_on_a_partial_run(tmp_path, capsys):
    """The four commands; a report of a partly run trial; a run folder planned from another spec is refused."""
    import json

    from skinoptics.cli import main

    p = write_spec(tmp_path, tiny_text(patients=3))
    run = tmp_path / "run"
    assert main(["trial", "plan", str(p), "--run", str(run)]) == 0
    assert (
        main(["trial", "run", str(p), "--run", str(run), "--engine", "serial", "--quiet", "--limit-shards", "1"]) == 0
    )
    capsys.readouterr()
    assert main(["trial", "status", str(run), "--json"]) == 0
    st = json.loads(capsys.readouterr().out)
    assert (st["cases"], st["cases_done"], st["complete"]) == (6, 2, False)
    assert main(["trial", "report", str(run)]) == 0
    assert "cases done 2 / 6" in (run / "report" / "summary.md").read_text()
    other = write_spec(tmp_path, tiny_text(patients=4), "other.toml")
    assert main(["trial", "run", str(other), "--run", str(run), "--engine", "serial", "--quiet"]) == 2
    assert "another spec" in capsys.readouterr().err
    assert main(["trial", "run", "--run", str(run), "--engine", "serial", "--quiet"]) == 0  # resume, no spec given
    assert trial_status(run)["complete"]


def test_issa_sampler_builds_the_skin_samplers_patients():
    """sampler = "issa": each patient equals skinoptics.tissue.population.patient_model of its draw."""
    from skinoptics.tissue.population import patient_model
    from skinoptics.tissue.population import sample_patients as draw
    from skinoptics.trials.population import build_patient, derive_seed, sample_trial_patients

    raw = tiny_raw()
    raw["population"] = dict(
        sampler="issa", sampling="random", patients=4, groups={"caucasian": 1}, lesions=raw["population"]["lesions"]
    )
    spec = spec_from_dict(raw, "issa.toml")
    rows = sample_trial_patients(spec.population, 4, 11)
    ref = draw("caucasian", 4, derive_seed(11, "issa", "caucasian") >> 1)
    for row, params in zip(rows, ref):
        assert row["skin_type"] == "caucasian"
        assert build_patient(row["phantom"], row["overrides"]).layers == patient_model(params).layers
    raw["population"]["groups"] = {"martian": 1}
    with pytest.raises(SpecError, match="population.groups.martian"):
        spec_from_dict(raw, "issa.toml")
