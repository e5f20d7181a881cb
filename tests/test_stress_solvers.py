"""Stress tier (issue 25): every registered solver, float32 and float64, over the whole stress box with exact zeros
(zero thickness, clear layers, μa = 0, μs = 0, index steps and TIR; :mod:`stress_stacks`), as batched tensors.

Per solver and dtype: values and gradients finite; 0 ≤ Rd and Rd + specular + T ≤ 1 (to :data:`RANGE_TOL`); float32 ≈ float64
within the solver's registered ``float32_tolerance`` (on inputs representable in float32); a stack a solver cannot
handle refused with a SkinOpticsError naming it, never a raw error or a NaN. The default tier solves 10,000 stacks
per two-flux solver, 1,000 for adding-table and 16 for the comparison-only reference (seconds); the slow tier 10,000
per solver
(``pytest -m slow tests/test_stress_solvers.py``). Hypothesis draws small batches on top, to shrink a failure.
"""

from __future__ import annotations

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from stress_stacks import stress_stacks

from skinoptics.errors import SkinOpticsError, ValidationError
from skinoptics.solvers import SOLVERS, reflectance
from skinoptics.tissue.properties import OpticalProperties

F32, F64 = torch.float32, torch.float64
#: The box's g range: [0, 0.98], the adding-table operators' range (g = 0.99 is checked apart).
G_MAX = 0.98
#: Out-of-range slack for rounding [dimensionless]: 1e-5 in float32, whose Rd agrees with float64 to ~1.6e-6 at
#: Rd ≈ 1 (near-lossless stacks: a sum conserving energy in float64 exceeds 1 by that); 1e-8 in float64, where a lossless
#: semi-infinite layer doubled ~30 times by the adding solvers keeps R + T − 1 at ~2^m eps (seen: 2.6e-9 for
#: μs 1.75e-3 /mm, g 0.98; the two-flux solvers stay below 1e-12).
RANGE_TOL = {F64: 1e-8, F32: 1e-5}


def _float32_exact(p: OpticalProperties) -> OpticalProperties:
    """``p`` rounded to float32 and back to float64, keeping broadcast dimensions (the shared indices)."""
    from dataclasses import replace

    from skinoptics.solvers._common import compact

    fields = ("mua", "mus", "g", "n", "thickness", "n_above", "n_below")
    return replace(p, **{f: compact(getattr(p, f)).float().double().expand(getattr(p, f).shape) for f in fields})


def _solve(method: str, p: OpticalProperties, dtype, grads: bool = True):
    """Rd, specular, T, absorbed, gradients (of Σ Rd + Σ T) and the count of NaN/inf gradient entries."""
    shared = SOLVERS[method].comparison_only  # the reference needs one set of indices: no gradient in n
    fields = {f: getattr(p, f) for f in ("mua", "mus", "g", "n", "thickness", "n_above", "n_below")}
    from skinoptics.solvers._common import compact

    fields = {f: compact(x).to(dtype).expand(x.shape) for f, x in fields.items()}
    leaves = {}
    for f in ("mua", "mus", "g", "thickness") + (() if shared else ("n",)):
        if grads:
            fields[f] = leaves[f] = fields[f].clone().requires_grad_()
    q = OpticalProperties.from_tensors(*fields.values(), validate=False)
    r = reflectance(q, method, "collimated")
    out = (r.diffuse, r.specular, r.transmittance, r.absorbed)
    bad_grad = 0
    if grads:
        (r.diffuse.sum() + r.transmittance.sum()).backward()
        finite_d = torch.isfinite(p.thickness).expand(p.mua.shape)
        for f, x in leaves.items():
            gx = x.grad.expand(p.mua.shape)
            bad_grad += int((~torch.isfinite(gx[finite_d] if f == "thickness" else gx)).sum())
    return tuple(x.detach() for x in out), bad_grad


def _check(method: str, seed: int, B: int, N: int = 4, p_edge: float = 0.3) -> dict:
    shared = SOLVERS[method].comparison_only
    p = _float32_exact(stress_stacks(seed, B, N, g_max=G_MAX, shared_indices=shared, p_edge=p_edge))
    counts, rd = {}, {}
    for dt in (F64, F32):
        (Rd, spec, T, absorbed), bad_grad = _solve(method, p, dt)
        bad_val = sum(int((~torch.isfinite(x)).sum()) for x in (Rd, spec, T, absorbed))
        out = int(((Rd < -RANGE_TOL[dt]) | (Rd + spec + T > 1 + RANGE_TOL[dt])).sum())
        counts[dt] = dict(stacks=B, nan_values=bad_val, nan_grads=bad_grad, out_of_range=out)
        rd[dt] = Rd.double()
    counts["max_f32_f64"] = float((rd[F32] - rd[F64]).abs().max())
    return counts


def _assert_clean(method: str, counts: dict):
    for dt in (F64, F32):
        c = counts[dt]
        assert c["nan_values"] == 0 and c["nan_grads"] == 0, (method, dt, c)
        assert c["out_of_range"] == 0, (method, dt, c)
    assert counts["max_f32_f64"] <= SOLVERS[method].float32_tolerance, (method, counts["max_f32_f64"])


def _size(method: str, slow: bool) -> int:
    # default tier by the solver's own cost: the comparison-only reference is slow, and a solver whose module is the
    # adding-table costs ~25x KM per stack
    if slow:
        return 10_000
    if SOLVERS[method].comparison_only:
        return 16
    return 1_000 if "adding_table" in SOLVERS[method].function else 10_000


@pytest.mark.parametrize("method", list(SOLVERS))
def test_stress_box(method):
    _assert_clean(method, _check(method, seed=0, B=_size(method, False)))


@pytest.mark.slow
@pytest.mark.parametrize("method", list(SOLVERS))
def test_stress_box_10000(method):
    counts = _check(method, seed=1, B=_size(method, True))
    print(method, counts)
    _assert_clean(method, counts)


@settings(max_examples=6, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(
    method=st.sampled_from(list(SOLVERS)),
    seed=st.integers(0, 2**31 - 1),
    N=st.integers(1, 6),
    p_edge=st.sampled_from([0.1, 0.5, 0.9]),
)
def test_stress_small_batches(method, seed, N, p_edge):
    # small batches where hypothesis can shrink the seed, the layer count and the share of exact edges (derandomized:
    # the same examples every run, so the default tier is not flaky)
    _assert_clean(method, _check(method, seed, B=2 if SOLVERS[method].comparison_only else 32, N=N, p_edge=p_edge))


@pytest.mark.parametrize("method", list(SOLVERS))
def test_outside_a_solvers_range_is_refused_or_solved(method):
    # g = 0.99 is in the physical box but outside the adding-table operators: finite, or a SkinOpticsError naming g
    p = stress_stacks(5, 8, 3, g_max=0.99, shared_indices=SOLVERS[method].comparison_only, p_edge=0.0)
    g = torch.full_like(p.mua, 0.99)
    q = OpticalProperties.from_tensors(p.mua, p.mus, g, p.n, p.thickness, p.n_above, p.n_below)
    try:
        r = reflectance(q, method)
    except ValidationError as e:
        assert e.field == "g" and "0.99" in str(e), str(e)
        return
    except SkinOpticsError as e:  # pragma: no cover - a refusal must still name what it refuses
        pytest.fail(f"{method}: unexpected refusal {e}")
    assert bool(torch.isfinite(r.diffuse).all())
