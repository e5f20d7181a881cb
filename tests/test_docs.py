"""The documentation (docs/: the results pages through myst-parser and the API reference, Sphinx autodoc +
autosummary + napoleon over the numpydoc docstrings) builds with warnings as errors: a docstring whose markup
breaks, a duplicate target, a results page that is missing or outside the toctree, a figure that is not there, or a
module that fails to import fails CI.

Builds a copy of docs/ in a temporary folder (autosummary writes its generated pages next to the sources), with
the repository's benchmarks/ and fitting/ linked beside it for the figures the results pages show; about 15-25 s
on 2 cores."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_api_reference_builds_without_warnings(tmp_path):
    import sphinx  # noqa: F401  (the test and docs extras: a missing one fails here, it does not skip)

    src = tmp_path / "docs"
    shutil.copytree(REPO / "docs", src, ignore=shutil.ignore_patterns("_build", "generated", "notebooks"))
    for folder in ("benchmarks", "fitting"):  # figures the results pages show from outside docs/
        (tmp_path / folder).symlink_to(REPO / folder, target_is_directory=True)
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
    pages = {p.name for p in (tmp_path / "html" / "api" / "generated").glob("*.html")}
    # every module of the package has a page
    for py in (REPO / "skinoptics").rglob("*.py"):
        mod = ".".join(py.relative_to(REPO).with_suffix("").parts).removesuffix(".__init__")
        if any(part.startswith("_") for part in mod.split(".")):
            continue
        assert f"{mod}.html" in pages, f"no API page for {mod}"
    # every results page is built, with the figures it shows
    for md in (REPO / "docs" / "results").glob("*.md"):
        assert (tmp_path / "html" / "results" / f"{md.stem}.html").is_file(), f"docs/results/{md.name} was not built"
    shown = list((tmp_path / "html" / "_images").glob("*.png"))
    assert any(p.name == "pareto.png" for p in shown) and any(p.name == "gallery.png" for p in shown)
