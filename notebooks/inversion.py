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
# # Inversion: chromophore maps from a rendered dermoscopy image
#
# Units: mm, 1/mm, nm. We render a small image with the virtual dermatoscope from known maps (epidermal melanin,
# blood, and a buried lesion whose top depth varies across the image), invert it with
# `skinoptics.inversion.fit_image`, and show the truth beside the recovered maps and their Gauss-Newton
# uncertainty. The pixel-wise fit treats every pixel as a 1-D stack, so the render switches the lateral spread off.

# %%
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import torch

from skinoptics.imaging import Camera
from skinoptics.imaging.dermatoscope import Dermatoscope
from skinoptics.inversion import fit_image
from skinoptics.tissue import load_phantom

torch.manual_seed(0)
model = load_phantom("vct-derma-model2")
H = W = 24
yy, xx = torch.meshgrid(
    torch.linspace(0, 1, H, dtype=torch.float64), torch.linspace(0, 1, W, dtype=torch.float64), indexing="ij"
)
truth = {"epidermal_melanin": (0.01 * 15**xx)[None], "blood": (0.01 * 8**yy)[None]}

# %% [markdown]
# ## 1. RGB image of pigmented skin (no lesion): melanin and blood

# %%
cam = Camera(torch.arange(400.0, 701.0, 10.0, dtype=torch.float64))
scope = Dermatoscope(cam, lateral=False, band_tolerance=0.0)
img = scope.render(model, truth).image
res = fit_image(
    img, model, camera=cam, free=("epidermal_melanin", "blood"), specular="polarised", noise_sigma=1.0 / 255.0
)
fig, ax = plt.subplots(2, 3, figsize=(9, 5.5))
for row, k in enumerate(("epidermal_melanin", "blood")):
    for col, (title, m) in enumerate(
        (("truth", truth[k][0]), ("recovered", res.params[k][0]), ("std (noise 1/255)", res.std[k][0]))
    ):
        im = ax[row, col].imshow(m.numpy(), cmap="viridis")
        ax[row, col].set_title(f"{k}: {title}", fontsize=8)
        fig.colorbar(im, ax=ax[row, col], fraction=0.046)
fig.tight_layout()
rel = {k: float(((res.params[k] - truth[k]).abs() / truth[k]).median()) for k in truth}
print("median relative error (noise-free image):", rel)
print("flagged identifiable:", {k: float(v.double().mean()) for k, v in res.identifiable.items()})

# %% [markdown]
# ## 2. Multispectral (8-band) image of a buried lesion: depth and melanin

# %%
bands = torch.tensor([420.0, 460.0, 500.0, 540.0, 560.0, 580.0, 620.0, 680.0], dtype=torch.float64)
depth = (0.02 + 0.2 * xx)[None]
maps = {
    "lesion_mask": torch.ones_like(depth),
    "lesion_depth_mm": depth,
    "epidermal_melanin": truth["epidermal_melanin"],
}
from skinoptics.imaging import reflectance_image  # noqa: E402

spec = reflectance_image(model, bands, maps).diffuse  # (1, 8, H, W), specular excluded
res2 = fit_image(
    spec,
    model,
    wavelengths=bands,
    free=("lesion_depth_mm", "epidermal_melanin"),
    specular="excluded",
    noise_sigma=0.01 * spec.permute(0, 2, 3, 1).reshape(-1, 8),
)
fig, ax = plt.subplots(1, 3, figsize=(9, 3))
for a, (title, m) in zip(
    ax,
    (
        ("true depth [mm]", depth[0]),
        ("recovered depth [mm]", res2.params["lesion_depth_mm"][0]),
        ("std [mm] (1 % noise)", res2.std["lesion_depth_mm"][0]),
    ),
):
    im = a.imshow(m.numpy(), cmap="magma")
    a.set_title(title, fontsize=8)
    fig.colorbar(im, ax=a, fraction=0.046)
fig.tight_layout()
print("lesion depth: median |error| [µm]:", 1000 * float((res2.params["lesion_depth_mm"] - depth).abs().median()))

# %% [markdown]
# ## Checks
# Asserted (the notebook test fails when they break): the images are noise-free and rendered with the model the
# fit inverts, so the fit recovers the maps to solver precision (far below the 5 % / 20 µm targets), melanin is
# flagged identifiable everywhere, and the uncertainties are positive and finite.

# %%
assert rel["epidermal_melanin"] < 1e-6 and rel["blood"] < 1e-4, rel
assert float(res.identifiable["epidermal_melanin"].double().mean()) == 1.0
depth_err_um = 1000 * float((res2.params["lesion_depth_mm"] - depth).abs().median())
assert depth_err_um < 0.01, depth_err_um
for std in (res.std["epidermal_melanin"], res2.std["lesion_depth_mm"]):
    assert bool(torch.isfinite(std).all() and (std > 0).all())
