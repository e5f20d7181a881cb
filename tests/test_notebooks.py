"""Execute the notebooks (jupytext percent scripts in notebooks/) with nbclient, as a user would run them; each ends
with checks (assertions on the physics it shows), so a notebook whose results go wrong fails here, not only one that
raises."""

import ast
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((REPO / "notebooks").glob("*.py"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes(path, tmp_path):
    import jupytext  # the test extra: a missing one fails here, it does not skip
    import nbclient

    nb = jupytext.read(path)
    client = nbclient.NotebookClient(
        nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    )
    client.execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_checks_something(path):
    # at least two assert statements on results, in code (not in comments or markdown)
    asserts = [n for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, ast.Assert)]
    assert len(asserts) >= 2, f"{path.name}: a notebook ends with checks (assertions) on what it shows"


def test_notebooks_are_paired_percent_scripts():
    # `jupyter lab notebooks/` (notebooks extra) opens them as notebooks; saving writes the paired .ipynb
    cfg = tomllib.loads((REPO / "pyproject.toml").read_text())
    assert cfg["tool"]["jupytext"]["formats"] == "ipynb,py:percent"
    assert any("jupytext" in d for d in cfg["project"]["optional-dependencies"]["notebooks"])
    for path in NOTEBOOKS:
        assert "format_name: percent" in path.read_text()[:400], f"{path.name} is not a jupytext percent script"
