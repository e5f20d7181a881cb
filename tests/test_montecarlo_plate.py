"""The Monte Carlo under a contact plate / immersion fluid: clear (non-scattering) layers and the medium above the skin
against independent values (issue 14, the geometry of ``mc_images_ref_immersion.pt`` / ``..._contact-plate.pt``).

Reference values
- A stack of clear layers at normal incidence keeps every packet on the axis, so its reflectance and transmittance
  are the incoherent sums of the beams between the Fresnel interfaces with Beer-Lambert attenuation inside each
  layer (Hecht, Optics §4.6; the adding of interfaces, computed here by a 2-flux recursion written for the test):
  ``R = r + (1 − r)² t² R' / (1 − r t² R')``, ``T = (1 − r) t T' / (1 − r t² R')``.
- A turbid half-space under an immersion medium: the project's adding-doubling solver (radiative transport by a
  different method, :mod:`skinoptics.solvers.adding_doubling`; 0.5 % median error against external MCML).
"""

from __future__ import annotations

import math

import pytest
import torch

from skinoptics import OpticalProperties
from skinoptics.experiments.mc_cases import CASES, incoherent_reflectance, plate_terms
from skinoptics.montecarlo import simulate
from skinoptics.solvers import reflectance

K_SIGMA = 4.0


def _fresnel0(n1, n2):
    return ((n1 - n2) / (n1 + n2)) ** 2


def _stack_rt(indices, transmissions):
    """Incoherent normal-incidence (R, T) of interfaces between ``indices``; ``transmissions[i]`` is the one-way
    internal transmittance of the layer between interface i and i + 1."""
    r_last = _fresnel0(indices[-2], indices[-1])
    R, T = r_last, 1.0 - r_last
    for i in range(len(indices) - 3, -1, -1):
        r, t = _fresnel0(indices[i], indices[i + 1]), transmissions[i]
        den = 1.0 - r * t * t * R
        R, T = r + (1.0 - r) ** 2 * t * t * R / den, (1.0 - r) * t * T / den
    return R, T


def _slab(mua, mus, g, n, d, n_above=1.0, n_below=1.0):
    t = lambda v: torch.tensor([v], dtype=torch.float64)  # noqa: E731  (1 wavelength, N layers)
    return OpticalProperties.from_tensors(t(mua), t(mus), t(g), t(n), torch.tensor(d), n_above, n_below)


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_clear_plate_fluid_and_absorbing_layer_match_the_fresnel_stack(backend):
    # air | glass 1.52, 0.5 mm | oil 1.47, 0.05 mm | clear absorber 1.53 (mua 2 /mm, 0.3 mm) | air: the geometry of the
    # contact-plate reference with a non-scattering "skin", traced by both kernels (numba: the default on CPU)
    n = 400_000
    idx = [1.0, 1.52, 1.47, 1.53, 1.0]
    t_abs = math.exp(-2.0 * 0.3)
    R, T = _stack_rt(idx, [1.0, 1.0, t_abs])
    r = simulate(
        _slab([0.0, 0.0, 2.0], [0.0, 0.0, 0.0], [0.0] * 3, idx[1:4], [0.5, 0.05, 0.3]),
        n,
        seed=7,
        progress=False,
        backend=backend,
    )
    r1 = _fresnel0(1.0, 1.52)
    assert float(r.specular[0]) == pytest.approx(r1, abs=1e-12)
    for got, ref in ((float(r.diffuse_reflectance[0]), R - r1), (float(r.transmittance[0]), T)):
        sig = math.sqrt(ref * (1 - ref) / n)
        assert abs(got - ref) < K_SIGMA * sig, (got, ref, sig)
    assert float(r.lost[0]) == 0.0
    # the absorbed weight is all in the absorber, none in the clear layers
    assert float(r.absorbed[0, 0]) == 0.0 and float(r.absorbed[0, 1]) == 0.0
    # power: a single pass through the absorber (t instead of t² on the way back) is rejected by many σ
    R2, _ = _stack_rt(idx, [1.0, 1.0, math.sqrt(t_abs)])
    assert abs((R2 - r1) - float(r.diffuse_reflectance[0])) > 5 * K_SIGMA * math.sqrt(R * (1 - R) / n)


def test_plate_terms_are_the_fresnel_stack():
    # the ballistic light and the white level the contact-plate reference is corrected with (mc_cases.plate_terms)
    case = CASES["contact-plate"]
    skin_n = torch.tensor([1.53, 1.53])
    ballistic, white = plate_terms(case, skin_n)
    R_all, _ = _stack_rt([1.0, case.plate_index, case.fluid_index, 1.53], [1.0, 1.0])
    R_p, _ = _stack_rt([1.0, case.plate_index, case.fluid_index], [1.0])
    assert torch.allclose(ballistic, torch.tensor(R_all - _fresnel0(1.0, case.plate_index), dtype=torch.float64))
    assert torch.allclose(white, torch.tensor(1.0 - R_p, dtype=torch.float64))
    # and the same as the fast path's plate (ContactPlate.reflectance_transmittance, written separately)
    from skinoptics.imaging import ContactPlate

    rp, tp = ContactPlate(case.plate_index, case.fluid_index).reflectance_transmittance()
    assert rp == pytest.approx(R_p, rel=1e-12) and tp == pytest.approx(1.0 - R_p, rel=1e-12)
    assert float(incoherent_reflectance([1.0, 1.5])) == pytest.approx(0.04, rel=1e-12)


@pytest.mark.parametrize("n_above", [1.33, 1.47])
def test_turbid_half_space_under_immersion_matches_adding_doubling(n_above):
    # skin-like half-space (n 1.4, albedo 0.99, g 0.8) under an immersion medium: MC diffuse reflectance against
    # adding-doubling; tolerance 4 σ of the MC plus 1 % for the AD quadrature
    p = _slab([0.1], [10.0], [0.8], [1.4], [math.inf], n_above=n_above)
    mc = simulate(p, 40_000, seed=11, progress=False)
    ad = float(reflectance(p, method="adding-doubling").diffuse.reshape(-1)[0])
    rd, se = float(mc.diffuse_reflectance[0]), float(mc.diffuse_reflectance_se[0])
    assert abs(rd - ad) < K_SIGMA * se + 0.01 * ad, (rd, ad, se)
    # power: the same medium in air reflects much less (total internal reflection at n 1.4 → 1)
    air = float(reflectance(_slab([0.1], [10.0], [0.8], [1.4], [math.inf]), method="adding-doubling").diffuse[..., 0])
    assert abs(rd - air) > 10 * (K_SIGMA * se + 0.01 * ad)
