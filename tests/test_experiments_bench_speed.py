"""``skinoptics bench --suite speed --quick`` runs end to end (slow: ~1 min of subprocesses)."""

import json
import math

import pytest


@pytest.mark.slow
def test_speed_suite_quick(tmp_path):
    from skinoptics.experiments.bench.speed import run_speed

    rows = run_speed(tmp_path, quick=True, progress=lambda *a: None)
    assert {r["row"] for r in rows} >= {"column/default", "patient/default", "patient/table_levels=33"}
    for r in rows:
        assert "failed" not in r.get("note", ""), r
        assert math.isfinite(r["seconds"]) and r["t_ref_s"] > 0 and r["peak_mb"] > 0
    table = next(r for r in rows if r["row"] == "patient/table_levels=33" and r["mode"] == "fwd")
    assert 0 < table["de00_p95"] < 0.05 and table["error_reference"] == "this code's exact default"
    rec = json.loads((tmp_path / "speed.json").read_text())
    assert len(rec["loadavg_before"]) == 3 and (tmp_path / "speed_summary.md").exists()
    assert not list(tmp_path.glob("_img_*.pt"))  # image scratch files removed
