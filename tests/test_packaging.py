"""Packaging: packages are discovered (setup.py: every package under skinoptics/, plus models/ as
skinoptics.models), and a real, non-editable wheel carries every sub-package and the data files: installed into a
fresh virtual environment, ``skinoptics phantoms`` runs from a folder outside the source tree."""

import subprocess
import sys
import sysconfig
import zipfile
from importlib import resources
from pathlib import Path

import pytest
from trial_helpers import tiny_text

REPO = Path(__file__).resolve().parents[1]


def test_package_data_present():
    assert resources.files("skinoptics.models").joinpath("vct-derma-model2.toml").is_file()
    assert resources.files("skinoptics.data").joinpath("hemoglobin_prahl.csv").is_file()


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    r = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(out), str(REPO)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    (whl,) = out.glob("skinoptics-*.whl")
    return whl


def test_wheel_has_every_package_and_data_file(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for init in (REPO / "skinoptics").rglob("__init__.py"):
        rel = init.relative_to(REPO).as_posix()
        assert rel in names, f"{rel} is missing from the wheel"
    data = [p for p in (REPO / "skinoptics" / "data").iterdir() if p.suffix in (".csv", ".pt")]
    models = [
        p
        for p in (REPO / "models").rglob("*")
        if p.is_file() and p.suffix in (".toml", ".json", ".csv", ".parquet", ".npz")
    ]
    assert data and models
    for p in data:
        assert f"skinoptics/data/{p.name}" in names, p
    for p in models:
        assert "skinoptics/models/" + p.relative_to(REPO / "models").as_posix() in names, p


def test_installed_wheel_runs_phantoms(wheel, tmp_path):
    # a fresh venv that sees this environment's dependencies (torch, ...) through a .pth file, but not the editable
    # install of the source tree (a .pth named inside a .pth is not processed), with the wheel installed into it
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    site = subprocess.run(
        [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    Path(site, "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    r = subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "-q", str(wheel)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    script = venv / "bin" / "skinoptics"
    assert script.exists(), "the wheel did not install the skinoptics console script"
    r = subprocess.run([str(script), "phantoms"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "vct-derma-model2" in r.stdout
    code = (
        "import skinoptics; from importlib import resources as r; print(skinoptics.__file__); "
        "print(r.files('skinoptics.data').joinpath('mc_images_ref_v2.pt').is_file())"
    )
    r = subprocess.run([str(py), "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    where, ref = r.stdout.split()
    assert where.startswith(site) and not where.startswith(str(REPO)), where  # the wheel's copy, not the source tree
    assert ref == "True"
    # the README's main job runs the installed package from the source checkout: the process pool's workers (forked
    # from Python's forkserver, which puts the current directory first) must import the installed copy, not the
    # checkout's skinoptics/ (which has no skinoptics.models); every case used to fail there
    spec = tmp_path / "tiny.toml"
    spec.write_text(tiny_text(patients=2, pixels=16, wavelengths=5))
    r = subprocess.run(
        [
            str(script),
            "--threads",
            "1",
            "trial",
            "run",
            str(spec),
            "--run",
            str(tmp_path / "run"),
            "--workers",
            "1",
            "--quiet",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert "0 errors" in r.stdout, r.stdout + r.stderr
