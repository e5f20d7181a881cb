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
# # Fast model vs Monte Carlo
#
# The analytic solvers treat every pixel column as a laterally infinite layered slab. Here they are checked against
# the project's Monte Carlo photon transport on the VCT-Derma Model 2 stack, with and without the lesion, at a few
# wavelengths: the same comparison `skinoptics validate` makes on its default grid (with more photons). The MC's
# standard error is shown as error bars.

# %%
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import torch

import skinoptics as so
from skinoptics import solvers
from skinoptics.montecarlo import simulate

model = so.load_phantom("vct-derma-model2")
wl = torch.tensor([450.0, 550.0, 650.0], dtype=torch.float64)
cases = {
    "no lesion": model.optical_properties(wl),
    "lesion at 145.8 µm": model.optical_properties(wl, lesion_depth_mm=0.1458),
}
fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
for ax, (name, props) in zip(axes, cases.items()):
    mc = simulate(props, 4000, seed=1, progress=False)
    ax.errorbar(
        wl, mc.diffuse_reflectance, yerr=2 * mc.diffuse_reflectance_se, fmt="ko", capsize=3, label="Monte Carlo (±2σ)"
    )
    for method in ("km", "diffusion"):
        rd = solvers.reflectance(props, method=method).diffuse
        ax.plot(wl, rd, "s--", label=method)
        print(
            f"{name:>18} {method:>16}: relative error",
            " ".join(f"{float(e):+.1%}" for e in (rd - mc.diffuse_reflectance) / mc.diffuse_reflectance),
        )
    ax.set_title(name)
    ax.set_xlabel("wavelength [nm]")
    ax.grid(alpha=0.3)
axes[0].set_ylabel("diffuse reflectance Rd")
axes[0].legend(fontsize=7)
fig.tight_layout()

# %% [markdown]
# ## Radial profile
# The diffusion solver also gives the radially resolved reflectance Rd(ρ) [1/mm²] that the lateral-spread model
# of the image pipeline builds on; compared here with the MC's radial tally at 550 nm.

# %%
props = model.optical_properties(torch.tensor([550.0], dtype=torch.float64))
edges = torch.linspace(0, 2.0, 41, dtype=torch.float64)
mc = simulate(props, 4000, seed=2, radial_bins_mm=edges, progress=False)
rho = 0.5 * (edges[1:] + edges[:-1])
fig, ax = plt.subplots(figsize=(5, 3.5))
ax.semilogy(rho, mc.radial_reflectance[0], "k.", label="Monte Carlo")
ax.semilogy(rho, solvers.radial_profile(props, rho)[0], "-", label="diffusion")
ax.set_xlabel("ρ [mm]")
ax.set_ylabel("Rd(ρ) [1/mm²]")
ax.legend()

# %% [markdown]
# ## Checks
# Asserted, so that the notebook test fails when they break: the MC reflectance is a fraction with a small error;
# the lesion darkens the skin at every wavelength, in MC and in both solvers; the radial profile falls off with
# distance in both; and the diffusion profile agrees with the MC tally where the MC has photons (0.1-1 mm).

# %%
mc_rd = {name: simulate(p, 4000, seed=1, progress=False) for name, p in cases.items()}
for r in mc_rd.values():
    assert bool(((r.diffuse_reflectance > 0) & (r.diffuse_reflectance < 1)).all())
    assert bool((r.diffuse_reflectance_se < 0.05 * r.diffuse_reflectance).all())
assert bool((mc_rd["lesion at 145.8 µm"].diffuse_reflectance < mc_rd["no lesion"].diffuse_reflectance).all())
for method in ("km", "km-calibrated", "diffusion"):
    a, b = (solvers.reflectance(p, method=method).diffuse for p in cases.values())
    assert bool((b < a).all()), method
prof_mc, prof_d = mc.radial_reflectance[0], solvers.radial_profile(props, rho)[0]
assert float(prof_mc[:4].mean()) > 10 * float(prof_mc[-10:].mean()) and bool((prof_d.diff() < 0).all())
mid = (rho > 0.1) & (rho < 1.0)
ratio = (prof_d[mid] / prof_mc[mid]).median()
print("diffusion / MC radial profile, median over 0.1-1 mm:", float(ratio))
assert 0.7 < float(ratio) < 1.3
