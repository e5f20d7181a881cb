"""The API reference (docs/api, Sphinx autodoc + autosummary + napoleon over the numpydoc docstrings) builds with
warnings as errors: a docstring whose markup breaks, a duplicate target, or a module that fails to import fails CI.

Builds a copy of docs/api in a temporary folder (autosummary writes its generated pages next to the sources), about
15-25 s on 2 cores."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_api_reference_builds_without_warnings(tmp_path):
    import sphinx  # noqa: F401  (the test and docs extras: a missing one fails here, it does not skip)

    src = tmp_path / "api"
    shutil.copytree(REPO / "docs" / "api", src, ignore=shutil.ignore_patterns("_build", "generated"))
    env = dict(os.environ, SKINOPTICS_ROOT=str(REPO), OMP_NUM_THREADS="1")
    r = subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html", str(src), str(tmp_path / "html")],
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
        cwd=tmp_path,
    )
    assert r.returncode == 0, f"sphinx-build -W failed:\n{r.stderr[-8000:]}"
    pages = {p.name for p in (tmp_path / "html" / "generated").glob("*.html")}
    # every module of the package has a page
    for py in (REPO / "skinoptics").rglob("*.py"):
        mod = ".".join(py.relative_to(REPO).with_suffix("").parts).removesuffix(".__init__")
        if any(part.startswith("_") for part in mod.split(".")):
            continue
        assert f"{mod}.html" in pages, f"no API page for {mod}"
