"""Accuracy bars and labels of the solvers a user can pick (issue 14): which ones earn their place.

Every method of :data:`skinoptics.solvers.METHODS` has a bar on the relative error of the diffuse reflectance Rd
against the 20 external MCML stacks of the dev set (``../shared/data/reference/mcml_layered_dev.json``: Table 2
with and without the lesion, and random skin stacks; median and 95th percentile over the stacks):

- fast modes (``km``, ``km-calibrated``, ``adding-table``) and the reference (``adding-doubling``): ≤ 2 % median,
  ≤ 5 % p95;
- ``diffusion``: ≤ 5 % median, ≤ 15 % p95.

A method that misses its bar is labelled *comparison only* (kept for comparisons and for the literature, never
the recommended choice), with one stated exception: ``km-calibrated`` misses the fast-mode bar but is the most
accurate Kubelka-Munk mode and the default image solver (the skin calibration was fitted through it), so it is
labelled *below bar* with its numbers. ``adding-table`` (issue 14: tabulated layer operators) meets the fast-mode
bar. The measured
numbers below are those recorded by ``python benchmarks/solvers_accuracy.py`` (``docs/accuracy.md``,
``benchmarks/solvers_accuracy.json``); ``tests/test_solvers_labels.py`` recomputes them from the dev set and
checks that each label follows from its bar.

The registry in ``solvers/__init__.py`` (:data:`skinoptics.solvers.SOLVERS`) keeps its own ``comparison_only``
flag for the *slow reference* (adding-doubling: never offered for images); this module adds the accuracy label,
which :func:`skinoptics.solvers.describe_solvers` shows in every CLI help that lists solvers.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["SolverLabel", "SOLVER_LABELS", "comparison_only", "label_text", "accuracy_tag"]

MEETS, BELOW, COMPARISON = "meets bar", "below bar", "comparison only"


@dataclass(frozen=True)
class SolverLabel:
    """Bar, recorded dev-set error and label of one solver (relative Rd errors as fractions, e.g. 0.05 = 5 %)."""

    method: str
    bar_median: float
    bar_p95: float
    dev_median: float
    dev_p95: float
    status: str  # MEETS, BELOW or COMPARISON
    note: str = ""

    @property
    def meets_bar(self) -> bool:
        return self.dev_median <= self.bar_median and self.dev_p95 <= self.bar_p95

    @property
    def comparison_only(self) -> bool:
        return self.status == COMPARISON


FAST_BAR = (0.02, 0.05)
DIFFUSION_BAR = (0.05, 0.15)

#: Recorded by ``benchmarks/solvers_accuracy.py`` on the 20 MCML dev stacks (see ``docs/accuracy.md``).
SOLVER_LABELS: dict[str, SolverLabel] = {
    "km-calibrated": SolverLabel(
        "km-calibrated",
        *FAST_BAR,
        0.0264,
        0.0776,
        BELOW,
        "the image default (speed on textured patients; the skin calibration was fitted through it), above the 2 %/5 % bar",
    ),
    "adding-table": SolverLabel(
        "adding-table",
        *FAST_BAR,
        0.0057,
        0.0283,
        MEETS,
        "six-stream adding, layer operators tabulated from the project's doubling (fast; indices per stack)",
    ),
    "km": SolverLabel("km", *FAST_BAR, 0.1282, 0.8516, COMPARISON, "Kubelka-Munk with Star's mapping"),
    "diffusion": SolverLabel(
        "diffusion",
        *DIFFUSION_BAR,
        0.1057,
        0.5321,
        COMPARISON,
        "δ-P1 diffusion fails on low-albedo (melanin, lesion) layers: Rd up to 2× too high",
    ),
    "adding-doubling": SolverLabel(
        "adding-doubling", *FAST_BAR, 0.0045, 0.0404, MEETS, "radiative-transport reference (slow)"
    ),
}


def comparison_only(method: str) -> bool:
    """Whether ``method`` is labelled comparison only (it misses its accuracy bar on the MCML dev set)."""
    lab = SOLVER_LABELS.get(method)
    return bool(lab and lab.comparison_only)


def label_text(method: str) -> str:
    """One-line label, e.g. ``"diffusion: comparison only (MCML dev-set Rd error 10.6/53.2 per cent median/p95;
    bar 5/15)"`` (no ``%`` sign, so it is safe in argparse help)."""
    lab = SOLVER_LABELS[method]
    return (
        f"{method}: {lab.status} (MCML dev-set Rd error {100 * lab.dev_median:.1f}/{100 * lab.dev_p95:.1f} per "
        f"cent median/p95; bar {100 * lab.bar_median:g}/{100 * lab.bar_p95:g})"
    )


def accuracy_tag(method: str) -> str:
    """``" [<label text>]"`` for :func:`skinoptics.solvers.describe_solvers` (empty for an unlabelled name)."""
    return f" [{label_text(method).split(': ', 1)[1]}]" if method in SOLVER_LABELS else ""
