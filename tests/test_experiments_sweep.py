"""The depth sweep: a small run writes the whole report atomically, refuses to overwrite, and shows the physics
the paper's figures imply (a lesion fades as it is lowered)."""

import json

import pytest

from skinoptics.cli import main
from skinoptics.errors import SkinOpticsError, ValidationError
from skinoptics.experiments.sweep import DEFAULT_DEPTHS_MM, PAPER_TABLE3, PAPER_TABLE4, SweepConfig, run_sweep


def test_default_grid_is_the_papers():
    assert len(DEFAULT_DEPTHS_MM) == 14 == len(PAPER_TABLE3) == len(PAPER_TABLE4)
    assert DEFAULT_DEPTHS_MM[0] == pytest.approx(0.0258) and DEFAULT_DEPTHS_MM[-1] == pytest.approx(0.2858)


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "report"
    cfg = SweepConfig(
        depths_mm=(0.0258, 0.1458, 0.2858),
        pixels=32,
        field_of_view_mm=6.0,
        lesion_radius_mm=1.5,
        wavelengths_nm=(400.0, 700.0, 11),
    )
    return out, run_sweep(out, cfg, progress=False)


def test_report_files(small_run):
    out, res = small_run
    for f in (
        "grey_vs_depth.md",
        "grey_vs_depth.csv",
        "grey_vs_depth.png",
        "hue_lightness_vs_depth.png",
        "figure_grid_vct-derma-model1.png",
        "figure_grid_vct-derma-model2.png",
        "sweep.csv",
        "summary.md",
        "sweep.json",
    ):
        assert (out / f).is_file(), f
    assert len(list((out / "images").glob("*.png"))) == 6
    data = json.loads((out / "sweep.json").read_text())
    assert len(data["rows"]) == 6
    assert not list(out.parent.glob("report.tmp-*"))  # the temporary folder was moved into place


def test_lesion_fades_with_depth(small_run):
    _, res = small_run
    for model in ("vct-derma-model1", "vct-derma-model2"):
        rs = [r for r in res["rows"] if r["model"] == model]
        contrast = [r["contrast"] for r in rs]
        assert contrast[0] > contrast[1] > contrast[2] > 0
        assert all(0 < r["mean_grey"] < 255 for r in rs)
    grey1 = [r for r in res["rows"] if r["model"] == "vct-derma-model1"]
    assert all(abs(r["lesion_a"]) < 0.05 and abs(r["lesion_b"]) < 0.05 for r in grey1)  # grey optics stay grey


def test_refuses_overwrite_and_bad_config(small_run, tmp_path):
    out, _ = small_run
    with pytest.raises(SkinOpticsError, match="exists"):
        run_sweep(out, SweepConfig(depths_mm=(0.1,), pixels=16), progress=False)
    with pytest.raises(ValidationError, match="depths_mm"):
        run_sweep(tmp_path / "x", SweepConfig(depths_mm=(3.0,)), progress=False)
    with pytest.raises(ValidationError, match="lesion_radius_mm"):
        run_sweep(tmp_path / "y", SweepConfig(lesion_radius_mm=6.0), progress=False)
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_cli(tmp_path, capsys):
    out = tmp_path / "cli"
    rc = main(
        [
            "sweep",
            "--out",
            str(out),
            "--depths-um",
            "25.8,205.8",
            "--pixels",
            "24",
            "--fov-mm",
            "6",
            "--radius-mm",
            "1.5",
            "--models",
            "vct-derma-model2",
            "--quiet",
        ]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "std over depths" in text and "report:" in text
    assert main(["sweep", "--out", str(out), "--quiet"]) == 2  # exists, no --force


def test_monte_carlo_overlay_runs(tmp_path):
    cfg = SweepConfig(
        models=("vct-derma-model1",),
        depths_mm=(0.1458,),
        pixels=16,
        field_of_view_mm=4.0,
        lesion_radius_mm=1.0,
        wavelengths_nm=(450.0, 650.0, 3),
        mc_depths_mm=(0.1458,),
        mc_photons=2000,
    )
    res = run_sweep(tmp_path / "mc", cfg, progress=False)
    (mc,) = res["mc"]
    assert mc["depth_um"] == pytest.approx(145.8) and 0 < mc["mean_grey"] < 255 and 0 < mc["contrast"] < 1
    assert "Monte Carlo overlay" in (tmp_path / "mc" / "summary.md").read_text()
