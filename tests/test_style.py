"""Lint: ``ruff check`` passes on the whole tree (rules in pyproject.toml's ``[tool.ruff]``), and ``ruff format
--check`` once the tree has been formatted (``[tool.skinoptics.style] format-checked = true``).

The test extra installs ruff, so CI (``.ci/run``, the README's test command) runs the linter through this test.
"""

import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _ruff() -> list[str]:
    exe = shutil.which("ruff") or str(Path(sys.executable).with_name("ruff"))
    if not Path(exe).exists():
        pytest.fail("ruff is not installed: it is in the test extra (pip install -e '.[test]')")
    return [exe]


def test_ruff_check():
    r = subprocess.run(
        [*_ruff(), "check", "--no-cache", "--output-format", "concise", "."],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, f"ruff check found problems (fix them, or `ruff check --fix`):\n{r.stdout}{r.stderr}"


def test_ruff_format_when_the_tree_is_formatted():
    cfg = tomllib.loads((REPO / "pyproject.toml").read_text())
    if not cfg["tool"]["skinoptics"]["style"]["format-checked"]:
        pytest.skip("tree not formatted yet: [tool.skinoptics.style] format-checked = false in pyproject.toml")
    r = subprocess.run(
        [*_ruff(), "format", "--check", "--no-cache", "."], cwd=REPO, capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, f"run `ruff format .`:\n{r.stdout}{r.stderr}"
