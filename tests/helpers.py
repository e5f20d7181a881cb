"""Helpers shared by several test modules (imported as ``helpers``: pytest puts ``tests/`` on ``sys.path``)."""

from __future__ import annotations

import json

import pytest
import torch

from skinoptics import OpticalProperties


def load_mcml_dev(shared_dir):
    """The 20 cases of ../shared/data/reference/mcml_layered_dev.json (external MCML runs)."""
    return json.loads((shared_dir / "data" / "reference" / "mcml_layered_dev.json").read_text())["cases"]


def mcml_case_props(case) -> OpticalProperties:
    """One MCML case (``layers`` with mua_per_mm, mus_per_mm, g, n, thickness_mm; n_above, n_below) as a
    ``(1, N)`` float64 stack."""
    layers = case["layers"]
    col = lambda key: torch.tensor([[lay[key] for lay in layers]], dtype=torch.float64)  # noqa: E731
    return OpticalProperties.from_tensors(
        col("mua_per_mm"),
        col("mus_per_mm"),
        col("g"),
        col("n"),
        col("thickness_mm")[0],
        case["n_above"],
        case["n_below"],
        layer_names=[lay["name"] for lay in layers],
    )


def registry_solvers(*, slow_references: bool = False, only=None) -> list:
    """Every solver of the registry (:data:`skinoptics.solvers.SOLVERS`) as pytest parameters, so a solver test
    covers a newly registered solver without an edit. ``slow_references``: mark the comparison-only references
    (adding-doubling) ``slow`` (for tests whose batch is too large for them in the default tier). ``only``: a
    predicate on the :class:`~skinoptics.solvers.Solver` entry."""
    from skinoptics.solvers import SOLVERS

    out = []
    for name, solver in SOLVERS.items():
        if only is not None and not only(solver):
            continue
        marks = [pytest.mark.slow] if slow_references and solver.comparison_only else []
        out.append(pytest.param(name, marks=marks, id=name))
    return out
