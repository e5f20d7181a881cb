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
# # skinoptics quick start: phantom → optical properties → dermoscopy image
#
# Units: mm, 1/mm, nm. This notebook loads the VCT-Derma Model 2 phantom, prints its optics at 600 nm (the paper's
# Table 2), computes the diffuse reflectance spectrum of healthy skin and of skin over a buried lesion, and renders
# a small dermoscopy image with the virtual dermatoscope.

# %%
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import torch

import skinoptics as so
from skinoptics import solvers
from skinoptics.cli import format_table
from skinoptics.imaging import Camera, CameraGeometry, disk_mask
from skinoptics.imaging.dermatoscope import Dermatoscope

model = so.load_phantom("vct-derma-model2")
print(format_table(model.table(600.0)))

# %% [markdown]
# ## Reflectance spectra
# `optical_properties` returns `(L, N)` tensors; `solvers.reflectance` gives the diffuse reflectance Rd
# (specular excluded) for collimated, normally incident light.

# %%
wl = torch.linspace(400, 700, 61, dtype=torch.float64)
healthy = solvers.reflectance(model.optical_properties(wl)).diffuse
fig, ax = plt.subplots(figsize=(6, 3.5))
ax.plot(wl, healthy, label="healthy skin")
for depth in (0.0258, 0.1458, 0.2858):
    rd = solvers.reflectance(model.optical_properties(wl, lesion_depth_mm=depth)).diffuse
    ax.plot(wl, rd, label=f"over the lesion, top at {depth * 1000:.1f} µm")
ax.set_xlabel("wavelength [nm]")
ax.set_ylabel("diffuse reflectance Rd")
ax.legend(fontsize=7)
ax.grid(alpha=0.3)
fig.tight_layout()

# %% [markdown]
# ## A dermoscopy image
# A 3 mm-diameter lesion 105.8 µm deep, 8 mm field of view, white LED, Nikon D5100 colours corrected to sRGB.

# %%
cam = Camera(
    torch.linspace(400, 700, 31, dtype=torch.float64),
    colour_correction=True,
    geometry=CameraGeometry(field_of_view_mm=8.0, image_size=(96, 96)),
)
mask = disk_mask((96, 96), cam.pixel_pitch_mm, 1.5)[:, 0]
result = Dermatoscope(cam).render(model, {"lesion_mask": mask}, lesion_depth_mm=0.1058)
fig, ax = plt.subplots(figsize=(3.5, 3.5))
ax.imshow(result.image[0].permute(1, 2, 0).clamp(0, 1))
ax.set_title("Model 2, lesion at 105.8 µm")
ax.axis("off")
print(
    "solved",
    result.stats["with_lesion"]["columns_solved"],
    "unique pixel columns of",
    result.stats["with_lesion"]["pixels"],
)
assert result.image.shape == (1, 3, 96, 96)

# %% [markdown]
# ## Checks
# The physics this notebook shows, asserted (the notebook test fails when one breaks): reflectance is a fraction;
# skin reflects more red than blue (haemoglobin and melanin absorb the blue);
# oxy-haemoglobin's 577 nm band shows as a dip below the red; a melanin lesion darkens the skin, less the deeper it
# lies; and the image is darker over the lesion than around it, in every channel.

# %%
assert bool(((healthy > 0) & (healthy < 1)).all())
assert float(healthy[wl >= 620].mean()) > 1.15 * float(healthy[wl <= 480].mean())
assert float(healthy[wl == 575]) < float(healthy[wl == 620])
over = [solvers.reflectance(model.optical_properties(wl, lesion_depth_mm=d)).diffuse for d in (0.0258, 0.1458, 0.2858)]
for shallow, deep in zip([*over], [*over[1:], healthy]):
    assert bool((shallow < deep).all()), "a deeper lesion must reflect more, and healthy skin most"
centre, corner = result.image[0, :, 48, 48], result.image[0, :, 2, 2]
assert bool((centre < corner).all()) and float(result.image.min()) >= 0.0 and float(result.image.max()) <= 1.0
