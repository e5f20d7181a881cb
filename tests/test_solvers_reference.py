"""Solvers against the external MCML dev set (../shared, skipped when absent). Test set only: nothing is fitted.

The fast test checks that every method returns valid values on the 20 layered stacks and that the δ-P1 radial
profile integrates to its total. The slow test holds the adding-doubling reference to the issue's accuracy
targets (median ≤ 3 %, p95 ≤ 8 %); KM and diffusion miss those targets (docs/accuracy.md) and are not asserted.
"""

import numpy as np
import pytest
import torch

from skinoptics.solvers import reflectance
from skinoptics.solvers.diffusion import diffusion_radial_binned

from helpers import load_mcml_dev, mcml_case_props, registry_solvers

F64 = torch.float64


@pytest.mark.parametrize("m", registry_solvers(slow_references=True))
def test_dev_stacks_valid(shared_dir, m):
    for c in load_mcml_dev(shared_dir):
        p = mcml_case_props(c)
        r = reflectance(p, m)
        assert 0 < float(r.diffuse) < 1
        assert abs(float(r.specular) - c["specular"]) < 1e-6  # MCML's specular: normal-incidence Fresnel


def test_dev_radial_profile_total(shared_dir):
    c = load_mcml_dev(shared_dir)[0]
    edges = torch.cat([torch.arange(101, dtype=F64) * 0.05, torch.logspace(np.log10(5.5), 2, 60, dtype=F64)])
    prof = diffusion_radial_binned(mcml_case_props(c), edges)
    total = float((prof * torch.pi * (edges[1:] ** 2 - edges[:-1] ** 2)).sum())
    assert abs(total / float(reflectance(mcml_case_props(c), "diffusion").diffuse) - 1) < 2e-3


@pytest.mark.slow
def test_adding_doubling_meets_targets(shared_dir):
    cases = load_mcml_dev(shared_dir)
    err = np.array(
        [
            float(reflectance(mcml_case_props(c), "adding-doubling").diffuse) / c["diffuse_reflectance"] - 1
            for c in cases
        ]
    )
    a = np.abs(err)
    assert np.median(a) <= 0.03 and np.percentile(a, 95) <= 0.08
