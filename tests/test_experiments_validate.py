"""Smoke tests of ``skinoptics validate`` (API and CLI) on a tiny grid."""

from __future__ import annotations

import argparse
import csv
import math

import pytest

from skinoptics.errors import ValidationError
from skinoptics.experiments import validate as V


def test_run_validation_tiny_grid(tmp_path, capsys):
    # the fast methods only (others may take tens of seconds); the default set is checked below
    methods = ("km", "diffusion")
    rep = V.run_validation(
        wavelengths=[450.0, 650.0],
        depths_mm=(0.0858,),
        grey_model="vct-derma-model1",
        n_photons=200,
        out_dir=tmp_path,
        progress=False,
        methods=methods,
    )
    # 2 Model-2 stacks × 2 wavelengths + 2 Model-1 stacks × 1 wavelength, per method
    assert len(rep.rows) == (2 * 2 + 2) * len(methods)
    assert rep.csv_path.is_file() and rep.plot_path.is_file() and rep.plot_path.stat().st_size > 1000
    with rep.csv_path.open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(rep.rows)
    assert {"model", "lesion_depth_mm", "wavelength_nm", "method", "rd", "mc_rd", "mc_rd_se", "rel_error"} <= set(
        rows[0]
    )
    for r in rep.rows:
        assert 0.0 < r["mc_rd"] < 1.0
        if r["note"]:  # a method that refuses a stack is recorded, not fatal
            assert math.isnan(r["rd"])
            continue
        assert 0.0 <= r["rd"] <= 1.0
        assert math.isclose(r["rel_error"], (r["rd"] - r["mc_rd"]) / r["mc_rd"])
    # the two long-standing methods run on every stack
    assert not any(r["note"] for r in rep.rows if r["method"] in ("km", "diffusion"))
    for m in methods:
        assert rep.summary[m]["mc_over_analytic"] > 0
    out = capsys.readouterr().out
    assert "MC/analytic run-time ratio" in out and "vct-derma-model2" in out


def test_cli_parser_and_run(tmp_path):
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    V.add_parser(sub)
    args = parser.parse_args(
        [
            "validate",
            "--photons",
            "100",
            "--wavelengths",
            "600",
            "--depths",
            "0.1458",
            "--grey-model",
            "none",
            "--no-plot",
            "--methods",
            "km,diffusion",
            "--out",
            str(tmp_path),
        ]
    )
    assert args.func is V.run
    assert args.func(args) == 0
    assert (tmp_path / "validate.csv").is_file()
    assert not (tmp_path / "validate_rd_error.png").exists()


def test_default_methods_are_the_solvers_methods():
    from skinoptics import solvers

    assert V._methods(None) == tuple(getattr(solvers, "METHODS", ("km", "diffusion")))


def test_raise_exception_bad_method():
    with pytest.raises(ValidationError):
        V.run_validation(methods=["ray-tracing"], n_photons=10, out_dir=None)
