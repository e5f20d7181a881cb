"""The ``adding-table`` solver (issue 14): tabulated layer operators, interfaces, energy, gradients, bad input.

References: the table against a fresh doubling at off-node points (:func:`layer_operators_by_doubling`, the
project's adding-doubling code on the same K directions, not the table); whole stacks against the full
adding-doubling reference (its own s-binned direction grid, 8 nodes per segment, no table); van de Hulst's exact slab
values quoted in the MCML manual (table 6.1); the hemispherical Fresnel reflectivity of
:func:`skinoptics.fresnel.diffuse_reflectivity` (64-point quadrature, a different integration). The dev-set bar is
checked in ``tests/test_solvers_labels.py``.
"""

from __future__ import annotations

import math

import pytest
import torch

from skinoptics import fresnel
from skinoptics.errors import ValidationError
from skinoptics.solvers import reflectance
from skinoptics.solvers.adding_table import (
    TABLE_FILE,
    build_table,
    interface_operators,
    layer_operators,
    layer_operators_by_doubling,
    load_table,
    stream_grid,
)
from skinoptics.tissue.properties import OpticalProperties

F64 = torch.float64


def stack(mua, mus, g, n, d, n_above=1.0, n_below=1.0, dtype=F64, grad=False):
    t = [torch.tensor(x, dtype=dtype).reshape(1, 1, -1) for x in (mua, mus, g, n)]
    if grad:
        for x in t:
            x.requires_grad_(True)
    th = torch.tensor(d, dtype=dtype)
    return OpticalProperties.from_tensors(*t, th, n_above, n_below), t


SKIN = ([0.02, 0.5, 0.07, 0.1, 0.07], [100.0, 40.0, 30.0, 35.0, 20.0], [0.9, 0.85, 0.8, 0.9, 0.76])
SKIN_N = [1.53, 1.34, 1.4, 1.39, 1.4]
SKIN_D = [0.02, 0.08, 0.15, 0.08, 1.5]


def test_table_matches_fresh_doubling_at_off_node_points():
    torch.manual_seed(3)
    tab = load_table()
    n = 40
    a = 1 - 0.6 * torch.rand(n, dtype=F64) ** 2  # skin-like albedos 0.4–1
    tau = 10 ** (torch.rand(n, dtype=F64) * 3 - 1.5)  # 0.03–30 (table + doubling)
    g = 0.7 + 0.25 * torch.rand(n, dtype=F64)
    R, T, Rc, Tc, E = layer_operators(tab, a, tau, g)
    mu, W, _ = stream_grid(tab.K)
    rel = []
    for i in range(n):  # the reference doubles each layer from its own thin start
        R0, T0, Rc0, Tc0, E0 = layer_operators_by_doubling(a[i : i + 1], tau[i : i + 1], g[i : i + 1], tab.K)
        # Lambertian-weighted hemispherical reflectance and transmittance, and the collimated sources: measured max
        # absolute error 3.4e-4 (of the incident flux) over these points, median relative 1.7e-4 (R) and below
        for x, y in ((R[i] @ W, R0[0] @ W), (T[i] @ W, T0[0] @ W), (Rc[i], Rc0[0]), (Tc[i], Tc0[0])):
            err = float((x.sum() - y.sum()).abs())
            assert err <= 1e-3, (i, err)
            rel.append(err / float(y.sum()))
        assert float((E[i] - E0[0]).abs()) < 1e-5
    assert float(torch.tensor(rel).median()) < 1e-3


def test_table_provenance_and_nodes_reproduce():
    assert TABLE_FILE.exists() and TABLE_FILE.stat().st_size < 2_000_000
    tab = load_table()
    p = tab.provenance
    assert p["command"] == "python fitting/adding_table.py" and p["K"] == tab.K == 6
    assert p["mcml_data_used"] is False and "grid" in p and "code_version" in p
    # a few stored nodes, recomputed now by the generator's doubling
    ia, it, ig = [3, 15], [5, 16], [4, 14]
    fresh = build_table(tab.K, tab.a_nodes[ia], tab.tau_nodes[it], tab.g_nodes[ig])
    stored = tab.values[ia][:, it][:, :, ig]
    assert torch.allclose(stored, fresh, rtol=1e-5, atol=1e-6)


def test_stacks_match_full_adding_doubling():
    # Table 2 skin (no lesion), with and without a 1.7-index lesion slab; AD is the independent reference here
    cases = [
        (SKIN[0], SKIN[1], SKIN[2], SKIN_N, SKIN_D),
        ([0.02, 0.3, 8.0, 0.07], [100.0, 40.0, 30.0, 20.0], [0.9, 0.85, 0.8, 0.76], [1.53, 1.34, 1.7, 1.4],
         [0.02, 0.06, 0.3, math.inf]),
    ]  # fmt: skip
    for mua, mus, g, n, d in cases:
        p, _ = stack(mua, mus, g, n, d)
        ad = float(reflectance(p, "adding-doubling").diffuse)
        at = float(reflectance(p, "adding-table").diffuse)
        assert at == pytest.approx(ad, rel=0.02)  # measured −0.17 % and +1.46 %


def test_van_de_hulst_slab():
    # MCML manual table 6.1 (van de Hulst 1980, exact): μa 1, μs 9, g 0.75, d 0.2 mm, n 1: Rd 0.09739, Tt 0.66096
    p, _ = stack([1.0], [9.0], [0.75], [1.0], [0.2])
    r = reflectance(p, "adding-table", chunk_elements=0)
    assert float(r.diffuse) == pytest.approx(0.09739, rel=2e-3)  # measured −0.03 %
    assert float(r.transmittance) == pytest.approx(0.66096, rel=1e-3)  # measured +0.01 %


@pytest.mark.parametrize("illumination", ["collimated", "diffuse"])
def test_energy_conserved_with_indices_varying_per_stack(illumination):
    torch.manual_seed(1)
    B, L, N = 5, 3, 4
    mua = 10 ** (torch.rand(B, L, N, dtype=F64) * 3 - 2)
    mus = 5 + 100 * torch.rand(B, L, N, dtype=F64)
    g = 0.6 + 0.35 * torch.rand(B, L, N, dtype=F64)
    n = 1.33 + 0.4 * torch.rand(B, 1, N, dtype=F64).expand(B, L, N)
    d = torch.tensor([0.02, 0.0, 0.3, 1.0], dtype=F64)  # a zero-thickness layer too
    p = OpticalProperties.from_tensors(mua, mus, g, n, d, 1.0, 1.2)
    r = reflectance(p, "adding-table", illumination)
    assert torch.allclose(r.energy_balance(), torch.ones(B, L, dtype=F64), atol=1e-12)
    assert bool((r.absorbed >= -1e-14).all()) and bool((r.absorbed[..., 1].abs() < 1e-14).all())
    # per-stack solves give the same numbers as the batch (indices differ per stack)
    for b in (0, 3):
        q = OpticalProperties.from_tensors(mua[b : b + 1], mus[b : b + 1], g[b : b + 1], n[b : b + 1], d, 1.0, 1.2)
        assert torch.allclose(reflectance(q, "adding-table", illumination).diffuse[0], r.diffuse[b], rtol=1e-12)


def test_diffuse_specular_is_the_hemispherical_fresnel_reflectivity():
    p, _ = stack([0.1], [10.0], [0.8], [1.4], [1.0])
    r = reflectance(p, "adding-table", "diffuse")
    assert float(r.specular) == pytest.approx(float(fresnel.diffuse_reflectivity(1.0, 1.4)), abs=1e-7)


def test_interface_conserves_flux_and_total_internal_reflection():
    n1, n2 = torch.tensor([1.7, 1.4, 1.4], dtype=F64), torch.tensor([1.34, 1.4, 1.0], dtype=F64)
    r12, r21, t12, t21 = interface_operators(n1, n2, 6)
    ones = torch.ones(3, 6, dtype=F64)
    assert torch.allclose((r12 + t12).sum(-2), ones, atol=1e-13)
    assert torch.allclose((r21 + t21).sum(-2), ones, atol=1e-13)
    assert torch.allclose(t12[1], torch.eye(6, dtype=F64), atol=1e-13)  # matched indices: identity
    # Lambertian light from the denser side: transmitted share (n_lo/n_hi)² (1 − r_ext), the exact reciprocity
    _, W, _ = stream_grid(6)
    for k, (a, b) in enumerate([(1.7, 1.34), (1.4, 1.0)]):
        expect = 1 - float(fresnel.diffuse_reflectivity(a, b))
        assert float((t12[[0, 2][k]] @ W).sum()) == pytest.approx(expect, abs=1e-6)


def test_gradcheck_small_stack():
    p, leaves = stack([0.3, 0.05], [40.0, 20.0], [0.85, 0.8], [1.4, 1.37], [0.1, 0.5], grad=True)

    def f(mua, mus, g, n):
        q = OpticalProperties.from_tensors(mua, mus, g, n, torch.tensor([0.1, 0.5], dtype=F64), 1.0, 1.0)
        r = reflectance(q, "adding-table", chunk_elements=0)
        return r.diffuse, r.transmittance

    assert torch.autograd.gradcheck(f, tuple(leaves), eps=1e-7, atol=1e-6, rtol=1e-4)


def test_no_nan_at_the_edges_of_the_parameter_box():
    # albedo 0 (μs 0) and 1 (μa 0), τ 0 (empty optics), huge τ, a zero-thickness layer, an infinite last layer
    mua = [1.0, 0.0, 0.0, 0.5, 0.0, 0.2]
    mus = [0.0, 50.0, 0.0, 1e5, 30.0, 20.0]
    g = [0.0, 0.98, 0.5, 0.9, 0.8, 0.9]
    n = [1.4, 1.5, 1.33, 1.7, 1.4, 1.4]
    d = [0.1, 0.2, 0.3, 5.0, 0.0, math.inf]
    for dtype in (torch.float32, F64):
        p, leaves = stack(mua, mus, g, n, d, dtype=dtype, grad=True)
        r = reflectance(p, "adding-table")
        loss = r.diffuse.sum() + r.transmittance.sum() + r.absorbed.sum()
        loss.backward()
        assert torch.isfinite(r.diffuse).all() and torch.isfinite(r.absorbed).all()
        assert all(torch.isfinite(x.grad).all() for x in leaves)
        assert float(r.energy_balance().detach()) == pytest.approx(1.0, abs=1e-5 if dtype == torch.float32 else 1e-12)


def test_bad_input_is_refused_with_the_field_and_range():
    p, _ = stack([0.1], [10.0], [0.99], [1.4], [1.0])
    with pytest.raises(ValidationError, match=r"g.*0\.99.*\[0, 0\.98\]"):
        reflectance(p, "adding-table")
    q, _ = stack([0.1], [10.0], [-0.2], [1.4], [1.0])
    with pytest.raises(ValidationError, match="g"):
        reflectance(q, "adding-table")
    ok, _ = stack([0.1], [10.0], [0.8], [1.4], [1.0])
    with pytest.raises(ValidationError, match="illumination"):
        reflectance(ok, "adding-table", "oblique")


def test_a_non_absorbing_stack_absorbs_nothing():
    # the energy balance of the result is an identity of the adding (absorption is a flux difference); what can
    # fail is each layer's absorption: zero without μa, for collimated and diffuse light
    p, _ = stack([0.0] * 3, [100.0, 40.0, 20.0], [0.9, 0.85, 0.8], [1.53, 1.34, 1.7], [0.02, 0.1, 0.5])
    for ill in ("collimated", "diffuse"):
        r = reflectance(p, "adding-table", ill)
        assert float(r.absorbed.abs().max()) < 1e-12
        assert float(r.diffuse + r.specular + r.transmittance) == pytest.approx(1.0, abs=1e-12)


def test_repeated_layers_are_solved_once_with_the_same_result():
    # an image repeats homogeneous layers over its pixels: the de-duplicated solve equals the per-stack one
    p1, _ = stack(SKIN[0], SKIN[1], SKIN[2], SKIN_N, SKIN_D)
    B = 100
    mua = p1.mua.expand(B, 1, 5).clone()
    mua[:, 0, 1] = torch.linspace(0.1, 5.0, B, dtype=F64)  # melanin varies per pixel, the rest is shared
    p = OpticalProperties.from_tensors(mua, p1.mus.expand(B, 1, 5), p1.g.expand(B, 1, 5), p1.n, p1.thickness, 1.0, 1.0)
    batch = reflectance(p, "adding-table").diffuse
    for b in (0, 57, 99):
        q = OpticalProperties.from_tensors(mua[b : b + 1], p1.mus, p1.g, p1.n, p1.thickness, 1.0, 1.0)
        assert float(reflectance(q, "adding-table").diffuse) == pytest.approx(float(batch[b]), rel=1e-12)


def test_repeated_columns_are_solved_once_with_the_same_result():
    # 150 columns, 3 distinct: the gathered solve equals the distinct ones, every output
    p1, _ = stack(SKIN[0], SKIN[1], SKIN[2], SKIN_N, SKIN_D)
    mua = torch.cat([p1.mua * f for f in (1.0, 2.0, 0.5)]).repeat(50, 1, 1)  # (150, 1, 5)
    B = mua.shape[0]
    p = OpticalProperties.from_tensors(mua, p1.mus.expand(B, 1, 5), p1.g.expand(B, 1, 5), p1.n, p1.thickness)
    r = reflectance(p, "adding-table")
    for b in (0, 4, 149):
        q = OpticalProperties.from_tensors(mua[b : b + 1], p1.mus, p1.g, p1.n, p1.thickness)
        s = reflectance(q, "adding-table")
        assert float(s.diffuse) == pytest.approx(float(r.diffuse[b]), rel=1e-12)
        assert torch.allclose(s.absorbed[0], r.absorbed[b], rtol=1e-12, atol=1e-15)
        assert float(s.transmittance) == pytest.approx(float(r.transmittance[b]), rel=1e-12, abs=1e-15)


def test_chunked_solve_and_gradient_equal_the_unchunked_one():
    torch.manual_seed(2)
    B, N = 40, 3
    mua = (10 ** (torch.rand(B, 1, N, dtype=F64) * 2 - 1.5)).requires_grad_(True)
    mus = 20 + 40 * torch.rand(B, 1, N, dtype=F64)
    p = OpticalProperties.from_tensors(
        mua, mus, torch.full_like(mus, 0.85), torch.full_like(mus, 1.4), [0.05, 0.2, 1.0]
    )
    whole = reflectance(p, "adding-table", chunk_elements=0)
    (g_whole,) = torch.autograd.grad(whole.diffuse.sum(), mua)
    parts = reflectance(p, "adding-table", chunk_elements=7 * N)  # 7 stacks per chunk
    (g_parts,) = torch.autograd.grad(parts.diffuse.sum(), mua)
    assert torch.allclose(parts.diffuse, whole.diffuse, rtol=1e-12)
    assert torch.allclose(g_parts, g_whole, rtol=1e-10)
    assert torch.allclose(parts.absorbed, whole.absorbed, rtol=1e-10, atol=1e-15)


def test_renders_an_image_with_gradients_and_the_tabulated_mode():
    # the solver through the whole pipeline (registry → Dermatoscope), exact and table_levels, gradients flow
    import skinoptics as so
    from skinoptics.imaging import Camera, CameraGeometry
    from skinoptics.imaging.dermatoscope import Dermatoscope

    model = so.load_phantom("vct-derma-model2")
    cam = Camera(torch.linspace(400, 700, 5, dtype=F64), geometry=CameraGeometry(1.2, (8, 8)))
    m0 = torch.tensor(0.02, dtype=F64, requires_grad=True)
    mask = torch.zeros(1, 8, 8, dtype=F64)
    mask[:, 3:6, 3:6] = 1.0
    maps = {"epidermal_melanin": m0 * torch.ones(1, 8, 8, dtype=F64), "lesion_mask": mask}
    out = Dermatoscope(cam, method="adding-table").render(model, maps, lesion_depth_mm=0.1)
    out.linear.sum().backward()
    assert torch.isfinite(out.linear).all() and torch.isfinite(m0.grad) and float(m0.grad) < 0  # melanin darkens
    with torch.no_grad():
        ramp = {"epidermal_melanin": torch.linspace(0.01, 0.1, 64, dtype=F64).reshape(1, 8, 8), "lesion_mask": mask}
        exact = Dermatoscope(cam, method="adding-table").render(model, ramp, lesion_depth_mm=0.1)
        tab = Dermatoscope(cam, method="adding-table", table_levels=9).render(model, ramp, lesion_depth_mm=0.1)
    # 9 levels over a 64-value melanin ramp: the render's multilinear table interpolates (measured 4.5e-3 of values
    # up to 0.49, the table mode's own error); a solver that the table mode broke would be off by far more
    diff = float((tab.linear - exact.linear).abs().max())
    assert 0 < diff < 1e-2
