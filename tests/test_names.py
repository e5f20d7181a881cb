"""Each public name of the package means one thing: no two modules of ``skinoptics/`` define the same public
top-level function, class or constant (issue 24: two ``sample_patients``, two ``check_wavelengths`` that behaved
differently, ``write_report``, ``summary_markdown`` and ``format_table`` twice each, ``SAMPLERS`` twice).

Read from the source with :mod:`ast` (no imports). Re-exports (``from .x import name``) are not definitions.
"""

import ast
from collections import defaultdict
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

#: The command-module protocol of the CLI: every command module defines these (skinoptics/cli.py calls them).
PROTOCOL = {"add_parser", "run", "main"}


def public_definitions(root: Path) -> dict[str, list[str]]:
    """Public top-level name → the modules (paths relative to ``root``) that define it."""
    seen = defaultdict(list)
    for f in sorted(root.rglob("*.py")):
        for node in ast.parse(f.read_text()).body:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                names = [node.name]
            elif isinstance(node, ast.Assign):
                names = [t.id for t in node.targets if isinstance(t, ast.Name)]
            elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
                names = [node.target.id]
            else:
                continue
            for name in names:
                if not name.startswith("_"):
                    seen[name].append(f.relative_to(root.parent).as_posix())
    return seen


def test_no_public_name_is_defined_twice():
    clashes = {n: m for n, m in public_definitions(REPO / "skinoptics").items() if len(m) > 1 and n not in PROTOCOL}
    assert not clashes, "public names defined in several modules (rename one):\n" + "\n".join(
        f"  {n}: {', '.join(m)}" for n, m in sorted(clashes.items())
    )


def test_the_scan_sees_a_clash(tmp_path):
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "a.py").write_text("def write_report():\n    pass\n\nSAMPLERS = {}\n")
    (pkg / "b.py").write_text(
        "from .a import SAMPLERS\n\n\ndef write_report(x):\n    pass\n\n\ndef _private():\n    pass\n"
    )
    found = {n: m for n, m in public_definitions(pkg).items() if len(m) > 1}
    assert found == {"write_report": ["pkg/a.py", "pkg/b.py"]}


def test_one_wavelength_grid_check():
    import pytest

    from skinoptics.errors import ValidationError
    from skinoptics.imaging.camera import checks
    from skinoptics.inversion import forward
    from skinoptics.spectra.wavelengths import check_wavelengths

    assert checks.check_wavelengths is forward.check_wavelengths is check_wavelengths
    # the camera's check used to accept a grid at or below 0 nm; the inversion's refused it
    with pytest.raises(ValidationError, match="wavelengths"):
        checks.check_wavelengths([0.0, 500.0, 600.0])
