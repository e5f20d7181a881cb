"""The contact plate as clear layers in the solver's stack (issue 14): :meth:`ContactPlate.cover`.

Independent references: a clear absorbing slab against the incoherent Fresnel / Beer-Lambert sum (Hecht, Optics
§4.6, written out here), and the escape-cone argument (Snell invariance: a parallel plate with air above lets out
only s = n sin θ < 1, so a diffusely emitting half-space under the plate returns about what it returns in air,
white-normalised by the plate's 1 − R_p, within the in-cone Fresnel differences of a few per cent; a semi-infinite
fluid instead would widen the cone and return 14-35 % more).
"""

from __future__ import annotations

import math

import pytest
import torch

from skinoptics.errors import ValidationError
from skinoptics.imaging import ContactPlate
from skinoptics.solvers import reflectance
from skinoptics.tissue import OpticalProperties

SOLVERS = ("km", "km-calibrated", "adding-table")


def _props(mua, mus, g, n, th, n_above=1.0):
    t = lambda v: torch.tensor([v], dtype=torch.float64).expand(3, len(v))  # noqa: E731
    return OpticalProperties.from_tensors(t(mua), t(mus), t(g), t(n), t(th)[0], n_above, 1.0)


@pytest.mark.parametrize("method", SOLVERS)
def test_clear_slab_against_incoherent_fresnel_beer_lambert(method):
    n, d, mua = 1.5, 1.0, 0.2
    r = ((n - 1.0) / (n + 1.0)) ** 2
    tb = math.exp(-mua * d)
    R = r + (1 - r) ** 2 * r * tb**2 / (1 - (r * tb) ** 2)
    T = (1 - r) ** 2 * tb / (1 - (r * tb) ** 2)
    res = reflectance(_props([mua], [0.0], [0.0], [n], [d]), method)
    total_r = res.diffuse + res.specular
    if method == "adding-table":  # exact beam; its internal reflections re-emitted into the most normal cell
        torch.testing.assert_close(total_r, torch.full_like(total_r, R), rtol=5e-3, atol=0)
        torch.testing.assert_close(res.transmittance, torch.full_like(total_r, T), rtol=1e-4, atol=0)
    else:
        # KM (documented approximation): the beam's part reflected at the lower face becomes Lambertian flux, most of
        # which the upper face then traps (R lands between r and the exact R; measured 0.050 vs 0.065); T is close.
        # Under a contact plate these internal beam reflections are < 1e-3 (glass/fluid/skin nearly matched).
        assert bool(((total_r > r) & (total_r < R)).all()), total_r
        torch.testing.assert_close(res.transmittance, torch.full_like(total_r, T), rtol=1e-2, atol=0)
    # power: the clear slab without its absorption (T = (1 − r)/(1 + r)) is far outside the tolerance
    assert abs(float(res.transmittance[0]) - (1 - r) / (1 + r)) > 0.1


def test_cover_builds_the_plate_layers():
    plate = ContactPlate(1.52, 1.47, plate_mm=0.17, fluid_mm=0.05)
    skin = _props([0.1], [10.0], [0.8], [1.4], [math.inf], n_above=1.47)
    st = plate.cover(skin)
    assert st.n_layers == 3
    assert st.n[0].tolist() == pytest.approx([1.52, 1.47, 1.4])
    assert st.thickness[0].tolist()[:2] == pytest.approx([0.17, 0.05])
    assert float(st.mus[..., :2].abs().max()) == 0.0 and float(st.mua[0, 1]) == 0.0
    assert float(st.n_above.max()) == 1.0 == float(st.n_above.min())


@pytest.mark.parametrize("method", SOLVERS)
def test_lambertian_emitter_under_a_parallel_plate_escapes_as_into_air(method):
    # a diffusely reflecting, weakly absorbing half-space (n 1.4): under a 1 mm glass + 50 µm oil plate with air
    # above, the white-normalised Rd stays within the in-cone Fresnel difference of Rd in air
    plate = ContactPlate(1.52, 1.47, plate_mm=1.0, fluid_mm=0.05)
    rp, _ = plate.reflectance_transmittance()
    half = dict(mua=[0.02], mus=[50.0], g=[0.8], n=[1.4], th=[math.inf])
    air = reflectance(_props(**half), method).diffuse
    under = reflectance(plate.cover(_props(**half, n_above=1.47)), method).diffuse / (1.0 - rp)
    fluid = reflectance(_props(**half, n_above=1.47), method).diffuse
    ratio = under / air
    assert float((ratio - 1.0).abs().max()) < 0.04, ratio  # measured 1.008 (km) - 1.022 (adding-table)
    # power: the old physics (a semi-infinite fluid above the skin) lets out far more
    assert float((fluid / air).min()) > 1.10, fluid / air


def test_plate_thicknesses_are_validated_with_field_value_and_range():
    with pytest.raises(ValidationError, match=r"plate_mm.*-0\.5.*\(0, 20\]"):
        ContactPlate(plate_mm=-0.5)
    with pytest.raises(ValidationError, match=r"fluid_mm.*7.*\[0, 5\]"):
        ContactPlate(fluid_mm=7.0)


@pytest.mark.parametrize("method", ("km-calibrated", "adding-table"))
def test_dermatoscope_plate_over_air_matches_the_mc_ratio(method):
    # uniform VCT-Derma Model 2, cross-polarised (ε = 0): the apparent reflectance under 0.17 mm glass 1.52 + 50 µm
    # oil 1.47 over the same in air; the MC (plate note, 40k photons per wavelength, SE 0.4 %) gives 1.045-1.05
    from skinoptics.imaging import Camera, CameraGeometry, Dermatoscope
    from skinoptics.tissue import load_phantom

    model = load_phantom("vct-derma-model2")
    cam = Camera(torch.linspace(420, 680, 6, dtype=torch.float64), geometry=CameraGeometry(1.0, (2, 2)))
    maps = {"lesion_mask": torch.zeros(1, 2, 2, dtype=torch.float64)}
    plate = ContactPlate(1.52, 1.47, plate_mm=0.17, fluid_mm=0.05)
    kw = dict(method=method, extinction_ratio=0.0, band_tolerance=0.0)
    air = Dermatoscope(cam, **kw).render(model, maps).reflectance
    under = Dermatoscope(cam, contact_plate=plate, **kw).render(model, maps).reflectance
    ratio = under / air
    # measured 1.034-1.037 (km-calibrated), 1.045-1.046 (adding-table); the old physics (semi-infinite fluid + plate sheet) gave 1.22-1.41, so this fails on it
    assert float((ratio - 1.047).abs().max()) < 0.02, ratio
