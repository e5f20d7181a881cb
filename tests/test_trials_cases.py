"""Issue 22: a trial solves each patient once for every device that shares its optics (skinoptics/trials/cases.py)."""

from __future__ import annotations

import json
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyarrow")
import pyarrow.parquet as pq  # noqa: E402

from skinoptics.imaging.dermatoscope import Dermatoscope  # noqa: E402
from skinoptics.trials import cases, plan_trial, spec_from_dict  # noqa: E402
from skinoptics.trials.manifest import MANIFEST  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from trial_helpers import tiny_text  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_thread")

#: A third device with the optics of "polarised" (cross-polarised, no plate, same extinction) under another LED.
SAME_OPTICS = """
[[devices]]
name = "polarised-warm"
illuminant = "LED-B1"
polarised = true
"""


def _clear():
    for f in (cases.make_dermatoscope, cases._geometry, cases._composed, cases._reference):
        f.cache_clear()
    getattr(cases, "_SHARED", {}).clear()


def _one_patient(tmp_path):
    raw = tomllib.loads(tiny_text(patients=1, pixels=16, wavelengths=8) + SAME_OPTICS)
    spec = spec_from_dict(raw, "tiny.toml")
    plan_trial(spec, tmp_path / "run")
    rows = pq.read_table(tmp_path / "run" / MANIFEST).to_pylist()
    ctx = dict(
        imaging_json=json.dumps(spec.data["imaging"], sort_keys=True),
        reference_json=json.dumps(spec.data["reference"], sort_keys=True),
        metrics=spec.data["metrics"],
    )
    return [dict(r, overrides=json.loads(r["overrides_json"])) for r in rows], ctx


def test_devices_sharing_optics_share_one_solve_and_get_their_own_render(tmp_path, monkeypatch):
    rows, ctx = _one_patient(tmp_path)
    assert [r["device"] for r in rows] == ["polarised", "raw", "polarised-warm"]
    renders = []
    real = Dermatoscope.render

    def counted(self, *a, **k):
        renders.append(self.polarised)
        return real(self, *a, **k)

    monkeypatch.setattr(Dermatoscope, "render", counted)
    _clear()
    shared = [cases.render_case(r, ctx) for r in rows]
    # one solve for the two cross-polarised devices, one for the non-polarised one, one for the ground truth
    assert len(renders) == 3, renders

    # each device rendered on its own (the path before the shared solve) gives the same metrics and images
    def per_device(scope, row, pkey, pixels, metrics, generator=None, device_json=None, imaging=None):
        return cases._render_scope(scope, row, pkey, pixels, metrics, generator)

    monkeypatch.setattr(cases, "_render", per_device)
    _clear()
    renders.clear()
    own = [cases.render_case(r, ctx) for r in rows]
    assert len(renders) == 4
    for (m1, img1, ref1), (m2, img2, ref2) in zip(shared, own):
        assert m1.keys() == m2.keys()
        for k in m1:
            assert m1[k] == m2[k] or (m1[k] != m1[k] and m2[k] != m2[k]), k  # equal, or both NaN
        np.testing.assert_array_equal(img1, img2)
        np.testing.assert_array_equal(ref1, ref2)
