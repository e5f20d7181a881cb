"""Tests of ``skinoptics fit`` and of the tabulated forward model."""

from __future__ import annotations

import argparse
import csv

import numpy as np
import pytest
import torch

from skinoptics.errors import ValidationError
from skinoptics.experiments import fit as fit_cli
from skinoptics.inversion import ForwardModel, fit_spectra
from skinoptics.inversion.forward import TableForward
from skinoptics.tissue import load_phantom

BANDS = torch.tensor([420.0, 460.0, 500.0, 540.0, 560.0, 580.0, 620.0, 680.0], dtype=torch.float64)


@pytest.fixture(scope="module")
def model():
    return load_phantom("vct-derma-model2")


def _parse(argv):
    parser = argparse.ArgumentParser(prog="skinoptics")
    fit_cli.add_parser(parser.add_subparsers(dest="command"))
    return parser.parse_args(["fit", *argv])


def test_cli_fit_csv(tmp_path, model, capsys):
    free = ("epidermal_melanin", "blood", "so2")
    x = {
        "epidermal_melanin": torch.tensor([0.02, 0.1], dtype=torch.float64),
        "blood": torch.tensor([0.03, 0.06], dtype=torch.float64),
        "so2": torch.tensor([0.6, 0.8], dtype=torch.float64),
    }
    spec = ForwardModel(model, BANDS, free).spectra(x).numpy()
    src = tmp_path / "spectra.csv"
    with open(src, "w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(["id"] + [f"R{int(w)}" for w in BANDS.tolist()])
        for i, row in enumerate(spec):
            wr.writerow([i] + [f"{v:.10f}" for v in row])
    out = tmp_path / "maps.csv"
    assert fit_cli.run(_parse([str(src), "-o", str(out)])) == 0
    rows = list(csv.DictReader(open(out)))
    assert len(rows) == 2
    assert np.allclose([float(r["epidermal_melanin"]) for r in rows], x["epidermal_melanin"].numpy(), rtol=1e-4)
    assert "epidermal_melanin" in capsys.readouterr().out
    # refuses to overwrite, bad suffix, missing input
    assert fit_cli.run(_parse([str(src), "-o", str(out)])) == 2
    assert fit_cli.run(_parse([str(src), "-o", str(tmp_path / "x.npz")])) == 2
    assert fit_cli.run(_parse([str(tmp_path / "none.csv"), "-o", str(tmp_path / "y.csv")])) == 2


def test_cli_fit_png_from_render(tmp_path):
    from skinoptics.experiments import lesion_image as render

    parser = argparse.ArgumentParser(prog="skinoptics")
    render.add_parser(parser.add_subparsers(dest="command"))
    png = tmp_path / "r.png"
    args = parser.parse_args(
        ["render", "-o", str(png), "--size", "8", "--radius-mm", "0.3", "--fov-mm", "2", "--wavelengths", "400:700:16"]
    )
    assert render.run(args) == 0
    out = tmp_path / "maps.npz"
    assert fit_cli.run(_parse([str(png), "-o", str(out), "--max-iter", "15", "--wavelengths", "400:700:16"])) == 0
    z = np.load(out)
    assert z["epidermal_melanin"].shape == (8, 8) and z["blood"].shape == (8, 8)
    assert np.isfinite(z["rmse"]).all() and "std_blood" in z.files and "identifiable_blood" in z.files


def test_read_spectra_csv_errors(tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text("a,b\n1,2\n")
    with pytest.raises(ValidationError):
        fit_cli.read_spectra_csv(p)


def test_table_forward_matches_exact_and_fits(model):
    free = ("epidermal_melanin", "blood")
    fm = ForwardModel(model, BANDS, free)
    tf = TableForward(fm, 48)
    assert tf.max_error(64) < 2e-3  # bilinear interpolation of a smooth model on a 48² grid
    x = {
        "epidermal_melanin": torch.tensor([0.02, 0.1], dtype=torch.float64),
        "blood": torch.tensor([0.03, 0.06], dtype=torch.float64),
    }
    y = fm.spectra(x)
    res = fit_spectra(y, BANDS, model, free, forward="table", table_levels=48)
    assert torch.allclose(res.params["epidermal_melanin"], x["epidermal_melanin"], rtol=0.05)
    with pytest.raises(ValidationError):
        fit_spectra(y, BANDS, model, free, forward="spline")
    with pytest.raises(ValidationError):
        TableForward(
            ForwardModel(model, BANDS, ("epidermal_melanin", "blood", "so2", "carotene", "eumelanin_ratio")), 4
        )


@pytest.mark.parametrize(
    "body, field, value, allowed",
    [
        ("0.2,0.3\n0.4,1.2\n", "row 2 (line 4), column 'R500'", "1.2", "[0, 1]"),
        ("0.2,-0.01\n", "row 1 (line 3), column 'R500'", "-0.01", "[0, 1]"),
        ("0.2,nan\n", "row 1 (line 3), column 'R500'", "nan", "[0, 1]"),
        ("0.2,0.3\n0.4\n", "row 2 (line 4)", "1 columns", "2 columns"),
        ("0.2,abc\n", "row 1 (line 3), column 'R500'", "'abc'", "a number"),
    ],
)
def test_read_spectra_csv_names_row_column_value_and_range(tmp_path, body, field, value, allowed):
    """Issue 25 item 9/10: reflectance outside [0, 1], a short row or text in a value is refused by file, row, column."""
    p = tmp_path / "spectra.csv"
    p.write_text("# comment\nR400,R500\n" + body)
    with pytest.raises(ValidationError) as exc:
        fit_cli.read_spectra_csv(p)
    msg = str(exc.value)
    assert str(p) in msg and f"field '{field}'" in msg and value in msg and allowed in msg


def test_cli_fit_refuses_reflectance_above_one(tmp_path, capsys):
    p = tmp_path / "spectra.csv"
    p.write_text("R450,R550,R650\n0.2,0.3,1.5\n")
    assert fit_cli.run(_parse([str(p), "-o", str(tmp_path / "out.csv")])) == 2
    err = capsys.readouterr().err
    assert "column 'R650'" in err and "1.5" in err and "[0, 1]" in err
    assert not (tmp_path / "out.csv").exists()
