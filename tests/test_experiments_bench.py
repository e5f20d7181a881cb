"""Smoke test of ``skinoptics bench --quick`` (issue 8): it runs, writes every output and its rows are sane.

No speed target here (speed targets live in benchmarks/); the error values are checked only for being finite and
for the MC noise floor being reported, not against thresholds computed by the code under test.
"""

import csv
import json

import pytest

from skinoptics.errors import ValidationError
from skinoptics.experiments import bench


def test_pareto_front_marks_non_dominated():
    rows = [
        dict(seconds=1.0, de_lesion_mean=3.0),
        dict(seconds=2.0, de_lesion_mean=1.0),
        dict(seconds=3.0, de_lesion_mean=2.0),
        dict(seconds=0.5, de_lesion_mean=5.0),
    ]
    assert sorted(bench.pareto_front(rows)) == [0, 1, 3]


def test_quick_bench_writes_outputs(tmp_path):
    if not bench.MC_REF.is_file():
        pytest.skip(f"MC reference {bench.MC_REF} absent")
    res = bench.run_bench(quick=True, out_dir=tmp_path, progress=False)
    for name in (
        "bench_errors.csv",
        "bench_errors_per_depth.csv",
        "bench_skip_rules.csv",
        "bench_scaling.csv",
        "bench.json",
        "pareto.png",
        "scaling.png",
        "summary.md",
    ):
        assert (tmp_path / name).is_file() and (tmp_path / name).stat().st_size > 0, name
    rows = list(csv.DictReader(open(tmp_path / "bench_errors.csv")))
    assert {r["solver"] for r in rows} == set(bench.BENCH_SOLVERS)
    for r in res["rows"]:
        assert r["seconds"] > 0 and r["seconds_het"] > 0 and r["de_lesion_mean"] >= 0 and r["mc_noise_mean"] > 0
        assert r["de_self"] >= 0 and r["n_wl"] >= 3
        assert r["torch_threads"] == 1 and r["torch"] and r["cpu"]
    assert any(r["pareto"] for r in res["rows"])
    for t in res["timing"]:
        assert t["finite"] and t["seconds"] > 0 and t["peak_mb"] > 0
    data = json.loads((tmp_path / "bench.json").read_text())
    assert data["recommended"] in {r["config"] for r in res["rows"]}
    # the skip rules are exact or bounded: the all-off render differs from the all-on one by far less than 1 ΔE00
    none = [r for r in res["skip_rows"] if r["skip"] == "all"]
    assert none and none[0]["de_vs_all_off_max"] < 0.01
    assert "Speed-up over MC" in (tmp_path / "summary.md").read_text()


def test_cli_registers_bench():
    from skinoptics.cli import build_parser

    args = build_parser().parse_args(["bench", "--quick", "--out", "x"])
    assert args.quick and args.out == "x" and args.func is bench.run


def test_grid_names():
    wl, quad, rng = bench.grid_nodes("u8")
    assert wl.numel() == 8 and float(wl[0]) == 400.0 and float(wl[-1]) == 700.0 and quad == "trapezoid"
    assert rng is None
    wl, quad, rng = bench.grid_nodes("p4")
    assert wl.numel() == 4 and quad == "projected" and rng == (400.0, 700.0)
    wl, quad, _ = bench.grid_nodes("c6")
    assert wl.numel() == 6 and quad == "projected" and 400 < float(wl[0]) < float(wl[-1]) < 700
    for bad in ("x8", "u", "p1", "c0", "u-3"):
        with pytest.raises(ValidationError) as e:
            bench.grid_nodes(bad)
        assert e.value.field == "grid"


def test_skip_names_turn_one_rule_off():
    from skinoptics.imaging import SkipRules

    assert bench.skip_setting("all") == (SkipRules(), bench.BAND_TOLERANCE)
    assert bench.skip_setting("none") == (SkipRules.none(), 0.0)
    assert bench.skip_setting("no-band") == (SkipRules(), 0.0)
    rules, band = bench.skip_setting("no-substrate")
    assert rules.substrate is False and rules.unique_columns and band == bench.BAND_TOLERANCE
    with pytest.raises(ValidationError):
        bench.skip_setting("no-lateral")


def test_bad_device_is_refused(tmp_path):
    with pytest.raises(ValidationError) as e:
        bench.run_bench(quick=True, out_dir=tmp_path, device="tpu", progress=False)
    assert e.value.field == "device"
    assert not any(tmp_path.iterdir())  # nothing written


def test_paths_are_passed_in_never_the_source_tree():
    from pathlib import Path

    from skinoptics.cli import build_parser

    args = build_parser().parse_args(["bench"])
    assert args.out == "bench_results" and not Path(args.out).is_absolute()  # relative to the current directory
    assert args.mc_ref is None and args.dev_accuracy == str(Path("benchmarks") / "solvers_accuracy.json")
    assert not hasattr(bench, "REPO")
    assert bench.MC_REF.name == "mc_images_ref_v2.pt" and bench.MC_REF.parent.name == "data"  # package data
