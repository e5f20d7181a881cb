"""Skin micro-structure (issue 20): seeded, anatomical scales, switchable, valid maps."""

import numpy as np
import pytest
import torch

from skinoptics.errors import ValidationError
from skinoptics.tissue import load_phantom
from skinoptics.tissue.lesion_types import compose_lesion
from skinoptics.tissue.microstructure import MicroStructure, skin_microstructure
from skinoptics.tissue.structures import rete_ridges

PITCH = 0.01


def test_rete_ridges_period_is_the_papilla_spacing():
    # the dominant spatial frequency of the ridge field (FFT, an independent measurement) is 1 / spacing
    n, spacing = 256, 0.1
    f = rete_ridges((n, n), PITCH, spacing_mm=spacing, jitter=0.0)[0, 0].numpy()
    P = np.abs(np.fft.fft2(f - f.mean())) ** 2
    fr = np.hypot(*np.meshgrid(np.fft.fftfreq(n, PITCH), np.fft.fftfreq(n, PITCH)))
    peak = fr.reshape(-1)[np.argmax(P.reshape(-1))]
    assert abs(peak - 1 / spacing) <= 1.0 / (n * PITCH) + 1e-9  # within one frequency bin [1/mm]


def test_rete_ridges_is_zero_at_the_papillae_and_one_on_the_borders():
    # regular lattice (jitter 0): papilla centres at ((k - 1) s); borders half-way between
    f = rete_ridges((60, 60), PITCH, spacing_mm=0.2, jitter=0.0)[0, 0]
    # pixel centre (j + 0.5) p = 0.195 mm is nearest to the papilla at x = y = 0.2 mm
    assert float(f[19, 19]) < 0.02  # 7 µm from the papilla centre: t = 2 d1/(d1 + d2) = 0.07
    assert float(f[19, 29]) > 0.95  # x = 0.295 mm, y = 0.195 mm: on the border between papillae 0.2 and 0.4


def test_seeded_and_different_seeds_differ():
    m = load_phantom("skin-caucasian")
    a = skin_microstructure(m, (40, 40), 0.025, seed=3)
    b = skin_microstructure(m, (40, 40), 0.025, seed=3)
    c = skin_microstructure(m, (40, 40), 0.025, seed=4)
    assert a.maps.keys() == b.maps.keys()
    for k in a.maps:
        assert torch.equal(a.maps[k], b.maps[k])
    assert any(not torch.equal(a.maps[k], c.maps[k]) for k in a.maps)


def test_off_adds_nothing():
    m = load_phantom("skin-caucasian")
    t = skin_microstructure(m, (20, 20), 0.025, options=MicroStructure.off())
    assert t.maps == {} and bool((t.surface_shading == 1).all())


def test_maps_keep_the_phantom_mean_and_stay_valid():
    m = load_phantom("skin-caucasian")
    t = skin_microstructure(m, (120, 120), 0.025, seed=1, options=MicroStructure(hair_count_per_mm2=0.0))
    # melanin and blood are modulated around the phantom's own (ISSA-calibrated) values
    base = m.layer("living_epidermis").melanin
    assert abs(float(t.maps["living_epidermis.melanin"].mean()) / base - 1) < 0.1
    # and the maps are accepted by the tissue model (its range checks) without NaN
    props = m.optical_properties(torch.tensor([500.0, 600.0], dtype=torch.float64), t.maps)
    assert bool(torch.isfinite(props.mua).all())
    assert float(t.surface_shading.min()) > 0 and float(t.surface_shading.max()) <= 1


def test_junctional_lesion_basal_melanin_follows_the_rete():
    m = load_phantom("skin-caucasian")
    mask = torch.ones(1, 1, 60, 60, dtype=torch.float64)
    comp = compose_lesion(m, "junctional-nevus-light", mask, pixel_pitch_mm=0.025, profiles={})
    t = skin_microstructure(comp.model, (60, 60), 0.025, maps=comp.maps, seed=0)
    key = next(k for k in t.maps if k.endswith("+basal_melanin.melanin") and k.startswith("basal_layer"))
    r = np.corrcoef(t.maps[key][0].reshape(-1).numpy(), t.fields["rete"][0].reshape(-1).numpy())[0, 1]
    assert r > 0.5


@pytest.mark.parametrize("name,value", [("rete_depth_mm", -0.01), ("furrow_shading", 1.5), ("mottling", float("nan"))])
def test_raise_exception_bad_option(name, value):
    with pytest.raises(ValidationError, match=name):
        MicroStructure(**{name: value})


def test_rete_ridges_memory_grows_with_the_pixels():
    # 512² pixels and 27k papillae: an all-pairs distance table would need 56 GB; the local search needs ~50 MB
    f = rete_ridges((512, 512), 0.01, spacing_mm=0.03, jitter=0.35)
    assert f.shape == (1, 1, 512, 512) and 0 <= float(f.min()) and float(f.max()) <= 1
