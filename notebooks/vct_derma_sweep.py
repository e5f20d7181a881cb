# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # The VCT-Derma experiment: lowering a melanin lesion through the skin
#
# The paper lowers a 1 mm thick lesion from 25.8 µm to 285.8 µm in 20 µm steps under a dermatoscope camera and
# reports the mean grey value of a crop around the lesion (its Tables 3 and 4). `skinoptics sweep` runs the same
# experiment; here at 64² pixels to keep the notebook quick (the command's default is 128²).

# %%
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from skinoptics.experiments.sweep import PAPER, SweepConfig, run_sweep

out = Path(tempfile.mkdtemp()) / "sweep"
res = run_sweep(out, SweepConfig(pixels=64), progress=False)
print((out / "grey_vs_depth.md").read_text())

# %% [markdown]
# ## Mean grey vs depth, beside the paper

# %%
fig, ax = plt.subplots(figsize=(6, 4))
for model, colour in (("vct-derma-model1", "grey"), ("vct-derma-model2", "brown")):
    rows = [r for r in res["rows"] if r["model"] == model]
    depths = [r["depth_um"] for r in rows]
    ax.plot(depths, [r["mean_grey"] for r in rows], "o-", color=colour, label=f"{model} (skinoptics)")
    ax.plot(depths, PAPER[model][0], "s--", color=colour, alpha=0.5, label=f"{model} (paper {PAPER[model][2]})")
ax.set_xlabel("lesion top depth [µm]")
ax.set_ylabel("mean grey [0–255]")
ax.legend(fontsize=7)
ax.grid(alpha=0.3)

# %% [markdown]
# ## Lesion colour: does deep melanin turn blue-grey?
# CIELAB b* < 0 means bluish. Model 1 has grey optics, so its lesion stays neutral; Model 2's colour comes only from
# the wavelength dependence of absorption and scattering.

# %%
fig, ax = plt.subplots(figsize=(6, 3.5))
for model in ("vct-derma-model1", "vct-derma-model2"):
    rows = [r for r in res["rows"] if r["model"] == model]
    ax.plot([r["depth_um"] for r in rows], [r["lesion_b"] for r in rows], "o-", label=f"{model} b*")
ax.axhline(0, color="k", lw=0.8)
ax.set_xlabel("lesion top depth [µm]")
ax.set_ylabel("lesion b*")
ax.legend(fontsize=7)
print(res["tyndall"])

# %% [markdown]
# ## The figure grid the command writes (the paper's Figures 3 and 4)

# %%
img = plt.imread(out / "figure_grid_vct-derma-model2.png")
fig, ax = plt.subplots(figsize=(12, 4))
ax.imshow(img)
ax.axis("off")

# %% [markdown]
# ## Checks
# Asserted (the notebook test fails when they break): grey values are 8-bit; in both models the lesion region
# lightens monotonically as the lesion goes deeper (less of the light reaching it comes back absorbed); and the
# grey-optics Model 1 lesion stays colour-neutral while Model 2's turns bluer (b* more negative) with depth.

# %%
for model in ("vct-derma-model1", "vct-derma-model2"):
    rows = sorted((r for r in res["rows"] if r["model"] == model), key=lambda r: r["depth_um"])
    grey = [r["mean_grey"] for r in rows]
    assert all(0 <= g <= 255 for g in grey)
    assert all(a < b for a, b in zip(grey, grey[1:])), (model, grey)
b1 = [abs(r["lesion_b"]) for r in res["rows"] if r["model"] == "vct-derma-model1"]
b2 = [abs(r["lesion_b"]) for r in res["rows"] if r["model"] == "vct-derma-model2"]
print("max |b*|: model 1", max(b1), "model 2", max(b2))
assert max(b1) < 1.0 < max(b2)
t2 = res["tyndall"]["vct-derma-model2"]
assert t2["b_last"] < t2["b_first"] < 0, t2
