"""Sphinx configuration of the skinoptics documentation: the results pages (``docs/results/*.md``, Markdown through
myst-parser) and the API reference (``docs/api``, built from the numpydoc docstrings).

Build: ``sphinx-build -W -b html docs docs/_build/html`` (``pip install -e ".[docs]"``);
``tests/test_docs.py`` runs the same build with warnings as errors.
"""

import os
import sys
from pathlib import Path

# the source tree (tests/test_docs.py builds a copy of docs/ elsewhere and names the tree in SKINOPTICS_ROOT)
ROOT = Path(os.environ.get("SKINOPTICS_ROOT", Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(ROOT))
os.environ.setdefault("OMP_NUM_THREADS", "1")

import skinoptics  # noqa: E402

project = "skinoptics"
author = "the skinoptics authors"
copyright = "the skinoptics authors, MIT licence"
release = version = skinoptics.__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "myst_parser",
]
templates_path = ["api/_templates"]
# only these are documentation sources: the folders beside them hold recorded outputs (reports, tables, figures)
# that the results pages link to or show
include_patterns = ["index.rst", "api/**", "results/**", "notebooks/**"]
exclude_patterns = ["_build", "api/generated/*.rst.bak"]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
# the results pages are read on GitHub as well: their links to recorded outputs outside docs/ (benchmarks/,
# fitting/) are plain relative links, which Sphinx cannot resolve as documents
myst_heading_anchors = 3

# numpydoc-style docstrings (Parameters / Returns / References sections) through napoleon
napoleon_google_docstring = False
napoleon_numpy_docstring = True
napoleon_use_rtype = False
napoleon_use_ivar = True  # "Attributes" sections as fields: dataclass fields are not described twice
napoleon_preprocess_types = False

autosummary_generate = True
autosummary_imported_members = False
autodoc_default_options = {"members": True, "show-inheritance": True, "undoc-members": False}
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_typehints_format = "short"
# the CLI modules print on import failure only; nothing here needs the heavy optional extras
autodoc_mock_imports: list[str] = []
# ref.python: a short name in a type field that several classes define (e.g. ``pixels``) links to one of them;
# ref.citation: a citation defined but cited only in prose
suppress_warnings = ["autosummary.import_cycle", "ref.python", "ref.citation"]
nitpicky = False

html_theme = "alabaster"
html_static_path: list[str] = []
html_title = f"skinoptics {release}"


# ---------------------------------------------------------------------------------------------------------------
# Docstrings are written for readers of the source first. Two plain-text habits there are reST markup to Sphinx:
# |x − y| (absolute values) reads as a substitution, and a citation label ([Sharma2005]) defined in several
# docstrings is one global name. Both are rewritten here, so a new docstring cannot break the -W build for them.
import re  # noqa: E402

_LITERAL = re.compile(r"(``.+?``|:\w+:`[^`]*`|`[^`]*`_?)")
_BARS = re.compile(r"(?<![\\|\w])\|(\S(?:[^|\n]*?\S)?)\|(?![_\w])")
# a literal or role glued to a following letter or superscript (``n``², :data:`N`²) is not markup to docutils
_GLUED = re.compile(r"(``[^`]+``|:\w+:`[^`]+`)(?=[^\s\-.,:;!?\\/'\")\]}>`])")
_CITE_DEF = re.compile(r"^(\s*)\.\. \[([A-Za-z][\w.-]*)\]")
_citation_owner: dict[str, list[str]] = {}  # label -> names of the objects that define it, in order


def _escape_bars(line: str) -> str:
    stripped = line.strip()
    if (stripped.startswith("|") and stripped.endswith("|")) or (stripped.startswith("+") and "-+" in stripped):
        return line  # grid-table rows
    line = _GLUED.sub(r"\1\\ ", line)
    parts = _LITERAL.split(line)
    return "".join(p if i % 2 else _BARS.sub(r"\\|\1\\|", p) for i, p in enumerate(parts))


def _process_docstring(app, what, name, obj, options, lines):
    in_math = False
    for i, line in enumerate(lines):
        stripped = line.strip()
        if stripped.startswith(".. math::"):
            in_math = True
            continue
        if in_math and stripped and not line.startswith((" ", "\t")):
            in_math = False
        if not in_math:
            lines[i] = _escape_bars(line)
    # citation labels defined in this docstring get a suffix when an earlier docstring defined the same label
    renames = {}
    for line in lines:
        m = _CITE_DEF.match(line)
        if m:
            label = m.group(2)
            owners = _citation_owner.setdefault(label, [])
            if name not in owners:  # autosummary and autodoc both process a docstring: key by object, not call
                owners.append(name)
            k = owners.index(name)
            if k:
                renames[label] = f"{label}-{k + 1}"
    for old, new in renames.items():
        for i, line in enumerate(lines):
            lines[i] = line.replace(f"[{old}]", f"[{new}]")


def _notebook_pages(app):
    """docs/notebooks/<name>.rst for each notebooks/*.py (jupytext percent script): its text and code, with a
    pointer to run it; written at build time so that a new notebook needs no docs edit."""
    out = Path(app.srcdir) / "notebooks"
    out.mkdir(exist_ok=True)
    names = sorted(p.stem for p in (ROOT / "notebooks").glob("*.py"))
    for name in names:
        text = (ROOT / "notebooks" / f"{name}.py").read_text()
        (out / f"{name}.py").write_text(text)
        title = next((ln[4:].strip() for ln in text.splitlines() if ln.startswith("# # ")), name)
        (out / f"{name}.rst").write_text(
            f"{title}\n{'=' * len(title)}\n\n``notebooks/{name}.py`` (open with ``jupyter lab notebooks/``, or run "
            f"``python notebooks/{name}.py``; ``tests/test_notebooks.py`` executes it with its checks).\n\n"
            f".. literalinclude:: {name}.py\n   :language: python\n"
        )
    (out / "index.rst").write_text(
        "Notebooks\n=========\n\n.. toctree::\n   :maxdepth: 1\n\n" + "".join(f"   {n}\n" for n in names)
    )


# A results page links the recorded reports it summarises (docs/sweep/summary.md, benchmarks/*.md, fitting/*.md):
# plain relative links that GitHub follows. They are not Sphinx documents (only index, api/, results/ and
# notebooks/ are), so in the HTML build they become download links to the file itself.
_REPORT_LINK = re.compile(r"(?<!!)\[([^\]\n]+)\]\(((?:\.\./)+[^)#\s]+\.md)(#[^)\s]*)?\)")


def _report_links(app, docname, source):
    if not docname.startswith("results/"):
        return
    here = Path(app.srcdir) / docname

    def sub(m):
        target = os.path.normpath(here.parent / m.group(2))
        if os.path.commonpath([target, os.path.normpath(Path(app.srcdir) / "results")]) == os.path.normpath(
            Path(app.srcdir) / "results"
        ):
            return m.group(0)  # another results page: a document link
        text = m.group(1).replace("`", "")
        return f"{{download}}`{text} <{m.group(2)}>`"

    source[0] = _REPORT_LINK.sub(sub, source[0])


def setup(app):
    app.connect("builder-inited", _notebook_pages)
    app.connect("source-read", _report_links)
    app.connect("autodoc-process-docstring", _process_docstring, priority=600)
