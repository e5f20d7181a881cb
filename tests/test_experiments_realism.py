"""Realism measures (issue 20): the 13 patch statistics against closed forms, and the two-sample test's range."""

import numpy as np
import pytest

from skinoptics.experiments.realism import FEATURES, patch_features, real_patches, two_sample_score

IDX = {f: i for i, f in enumerate(FEATURES)}


def grey_patch(values):
    return np.repeat(np.asarray(values, dtype=np.uint8)[..., None], 3, -1)[None]


def test_flat_patch_reads_as_the_floor():
    f = patch_features(grey_patch(np.full((32, 32), 128)))[0]
    assert f[IDX["L_std"]] == pytest.approx(0, abs=1e-9) and f[IDX["grad_L"]] == pytest.approx(0, abs=1e-9)
    assert f[IDX["logP_2_4px"]] == pytest.approx(-4.0) and f[IDX["corr_L_b"]] == 0
    # sRGB 128 grey by hand: Y = ((128/255 + 0.055)/1.055)^2.4 = 0.21586, L* = 116 Y^(1/3) - 16 = 53.585
    assert f[IDX["L_mean"]] == pytest.approx(53.585, abs=0.02)


def test_two_level_patch_std_is_half_the_step():
    v = np.full((32, 32), 100)
    v[:, 16:] = 160
    f = patch_features(grey_patch(v))[0]
    lo = patch_features(grey_patch(np.full((32, 32), 100)))[0][IDX["L_mean"]]
    hi = patch_features(grey_patch(np.full((32, 32), 160)))[0][IDX["L_mean"]]
    assert f[IDX["L_std"]] == pytest.approx((hi - lo) / 2, rel=1e-9)


def test_fine_stripes_put_their_power_in_the_finest_band():
    x = np.arange(32)
    v = 128 + 40 * np.sin(2 * np.pi * x / 3)[None, :].repeat(32, 0)  # period 3 px
    f = patch_features(grey_patch(np.round(v)))[0]
    bands = [f[IDX[k]] for k in ("logP_2_4px", "logP_4_8px", "logP_8_16px", "logP_16_32px")]
    assert int(np.argmax(bands)) == 0


def test_two_sample_score_reads_same_and_different_sets():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(400, 3))
    same = rng.normal(size=(400, 3))
    far = rng.normal(size=(400, 3)) + 3.0
    ga, gb = np.arange(400) // 10, np.arange(400) // 10
    assert two_sample_score(a, ga, same, gb, [0, 1, 2])["auc"] < 0.62
    assert two_sample_score(a, ga, far, gb, [0, 1, 2])["auc"] > 0.97


def test_real_patches_skip_cleanly_when_absent(tmp_path):
    assert real_patches(tmp_path / "none.npz") is None
    data = real_patches()
    if data is None:
        pytest.skip("the PH² dev patches (../shared/data/dermoscopy) are absent")
    patches, ids = data
    assert patches.shape[1:] == (32, 32, 3) and len(ids) == len(patches)
