"""The Python examples of the README and of the results pages (docs/results/*.md) run as written, and the README's
test command is exactly what .ci/run runs."""

import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text()


def test_python_examples_run():
    blocks = re.findall(r"```python\n(.*?)```", README, flags=re.S)
    assert blocks
    for code in blocks:
        exec(compile(code, "README.md", "exec"), {})


@pytest.mark.parametrize("page", sorted((REPO / "docs" / "results").glob("*.md")), ids=lambda p: p.name)
def test_results_pages_python_examples_run(page):
    for code in re.findall(r"```python\n(.*?)```", page.read_text(), flags=re.S):
        exec(compile(code, str(page.relative_to(REPO)), "exec"), {})


def test_ci_runs_the_readme_test_command():
    commands = [c.strip() for c in re.findall(r"```bash\n(.*?)\n\s*```", README, flags=re.S)]
    test_cmd = next(c for c in commands if "pytest" in c).strip()
    ci = (REPO / ".ci" / "run").read_text()
    assert test_cmd in ci.splitlines()
