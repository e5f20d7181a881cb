"""The Monte Carlo reference takes the lesion-type description (montecarlo.inclusion.lesion_cylinder)."""

import pytest
import torch

from skinoptics.errors import ValidationError
from skinoptics.montecarlo.inclusion import lesion_cylinder
from skinoptics.tissue import load_phantom
from skinoptics.tissue.lesion_types import compose_lesion

WL = torch.tensor([450.0, 650.0], dtype=torch.float64)


def test_cylinder_is_the_composed_piece():
    host = load_phantom("fitzpatrick-ii")
    cyl = lesion_cylinder(host, "blue-nevus", WL, 2.0)
    ret = "reticular_dermis" if "reticular_dermis" in host.layer_names else "dermis"  # the landmark's layer
    z_dermis = sum(l.thickness_mm for l in host.layers[: host.layer_names.index(ret)])
    assert cyl.top_mm == pytest.approx(z_dermis + 0.1, abs=1e-12)  # reticular_dermis.top + offset 0.1 mm
    assert cyl.thickness_mm == pytest.approx(0.8, abs=1e-12)
    mua, _, _, n = cyl.optics(2, WL)
    dermis = host.optical_properties(WL)
    i = dermis.layer_names.index(ret)
    assert bool((mua > dermis.mua[:, i]).all()) and torch.equal(n, dermis.n[:, i])
    with pytest.raises(ValidationError, match="one piece"):
        lesion_cylinder(host, "junctional-nevus-dense", WL, 2.0)


@pytest.mark.slow
def test_infinite_cylinder_matches_the_layered_column():
    # An infinitely wide inclusion is the composed 1-D column: two independent MC runs agree within 4 sigma.
    from skinoptics.montecarlo import simulate

    host = load_phantom("fitzpatrick-ii")
    cyl = lesion_cylinder(host, "blue-nevus", WL, float("inf"))
    a = simulate(host.optical_properties(WL), 20000, seed=1, inclusion=cyl, progress=False)
    mask = torch.ones(1, 1, 1, dtype=torch.float64)
    comp = compose_lesion(host, "blue-nevus", mask)
    col = comp.model.optical_properties(WL, comp.maps).reshape_batch()
    b = simulate(col, 20000, seed=2, progress=False)
    se = torch.sqrt(a.diffuse_reflectance_se**2 + b.diffuse_reflectance_se**2)
    assert bool(((a.diffuse_reflectance - b.diffuse_reflectance).abs() < 4 * se).all()), (
        a.diffuse_reflectance,
        b.diffuse_reflectance,
        se,
    )
