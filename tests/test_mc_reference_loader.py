"""One Monte Carlo reference loader (issue 24 item 3): weights_only, a schema version, errors naming the key."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import pytest
import torch

from skinoptics.errors import SkinOpticsError, ValidationError
from skinoptics.montecarlo.reference import SCHEMA_VERSION, load_mc_reference, save_mc_reference

DATA = Path(str(resources.files("skinoptics.data")))
SHIPPED = sorted(DATA.glob("mc_images_ref_*.pt"))
KEY = dict(model="vct-derma-model2", wl=[450.0, 550.0], fov=6.0, px=3, r=1.5, photons=100, seed=0)


def _images():
    g = torch.Generator().manual_seed(0)
    return {0.1: [torch.rand(1, 2, 3, 3, generator=g, dtype=torch.float64) for _ in range(2)]}


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_references_load_as_schema_1(path):
    ref = load_mc_reference(path)
    assert ref["schema"] == 1 == SCHEMA_VERSION
    n, L = ref["key"]["px"], len(ref["key"]["wl"])
    assert ref["images"] and all(h.shape == (1, L, n, n) for hs in ref["images"].values() for h in hs)


def test_round_trip_writes_the_schema(tmp_path):
    p = save_mc_reference(tmp_path / "r.pt", KEY, _images(), {"command": "test"})
    raw = torch.load(p, weights_only=True)
    assert raw["schema"] == SCHEMA_VERSION and raw["provenance"] == {"command": "test"}
    back = load_mc_reference(p)
    torch.testing.assert_close(back["images"][0.1][1], _images()[0.1][1], rtol=0, atol=0)
    assert list(tmp_path.iterdir()) == [p]  # no temporary file left behind


class _NotData:
    pass


def test_bad_files_are_refused(tmp_path):
    p = tmp_path / "r.pt"
    torch.save(dict(schema=2, key=KEY, images=_images()), p)
    with pytest.raises(ValidationError) as e:
        load_mc_reference(p)
    assert e.value.field == "schema" and str(p) in str(e.value)
    torch.save(dict(key={k: v for k, v in KEY.items() if k != "wl"}, images=_images()), p)
    with pytest.raises(ValidationError) as e:
        load_mc_reference(p)
    assert e.value.field == "key.wl"
    torch.save(dict(key=KEY, images={0.1: [torch.zeros(1, 2, 4, 4)] * 2}), p)
    with pytest.raises(ValidationError) as e:
        load_mc_reference(p)
    assert e.value.field == "images[0.1]"
    torch.save(dict(key=KEY, images=_images(), extra=_NotData()), p)  # would run code on a plain torch.load
    with pytest.raises(SkinOpticsError, match="not a readable Monte Carlo reference"):
        load_mc_reference(p)
    with pytest.raises(SkinOpticsError, match="not found"):
        load_mc_reference(tmp_path / "absent.pt")
    with pytest.raises(ValidationError):
        save_mc_reference(tmp_path / "bad.pt", KEY, {0.1: [torch.zeros(1, 2, 3, 3)]})
    assert not (tmp_path / "bad.pt").exists()
