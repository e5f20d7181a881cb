"""The bench's scenes: the image-validation scene with its MC reference (error side) and the heterogeneous scene
(speed side); the error rows, the skip-rule rows and the heterogeneous timing of a configuration."""

from __future__ import annotations

import json
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from ...errors import SkinOpticsError
from .config import (
    BENCH_DEVICE,
    CONVERGED_GRID,
    DEV_KEYS,
    HET_SIZE,
    MC_DEVICE,
    REFERENCE_SOLVERS,
    SKIP_RULES,
    SPECTRAL_RANGE_NM,
    BenchConfig,
    bench_camera,
    grid_nodes,
    progress_bar,
    progress_write,
    skip_setting,
)

__all__ = [
    "ReferenceScene",
    "ErrorScene",
    "dev_errors",
    "error_rows",
    "het_scene",
    "het_seconds",
    "skip_rule_rows",
    "sync_device",
]


def sync_device(device):
    import torch

    if str(device).startswith("cuda"):
        torch.cuda.synchronize()


def dev_errors(path: Path) -> dict:
    if not path.is_file():
        return {}
    summ = json.loads(path.read_text()).get("dev_summary", {})
    out = {}
    for solver, prefix in DEV_KEYS.items():
        for k, v in summ.items():
            if k.startswith(prefix):
                out[solver] = dict(dev_median=v["median"], dev_p95=v["p95"])
                break
    return out


class ReferenceScene:
    """A cached Monte Carlo reference (:func:`skinoptics.montecarlo.reference.load_mc_reference`) and the scene it
    was made on: the phantom, the MC-reading camera, the lesion disk and the regions scored, and the fast path
    rendered on the same grid. The bench's :class:`ErrorScene` and the reference cases'
    :class:`~skinoptics.experiments.mc_cases.CaseScene` are this scene.

    Attributes: ``key``, ``images``, ``provenance`` (the file's), ``model``, ``n`` [px], ``fov`` [mm], ``radius``
    [mm], ``pitch`` [mm/px], ``mc_cam`` (the :data:`MC_DEVICE` camera on the file's wavelengths), ``mask`` (the
    lesion disk ``(1, n, n)``) and the region masks ``core`` (r < 0.7 R), ``inside`` (r < R), ``skin`` (r > 1.5 R).
    """

    def __init__(self, stored: dict, model, device="cpu"):
        import torch

        from ...imaging import CameraGeometry, disk_mask
        from ...imaging.dermatoscope import camera_from_device

        self.key, self.images = stored["key"], stored["images"]
        self.provenance = stored.get("provenance", {})
        self.model, self.device = model, device
        n = self.key["px"]
        self.n, self.fov, self.radius = n, self.key["fov"], self.key["r"]
        self.mc_cam = camera_from_device(
            dict(MC_DEVICE, quadrature="projected", spectral_range_nm=SPECTRAL_RANGE_NM),
            wavelengths=torch.tensor(self.key["wl"], dtype=torch.float64),
            geometry=CameraGeometry(self.fov, (n, n)),
        )
        pitch = self.pitch = self.mc_cam.pixel_pitch_mm
        yy, xx = np.mgrid[0:n, 0:n]
        r = np.hypot((xx + 0.5 - n / 2) * pitch, (yy + 0.5 - n / 2) * pitch)
        self.core, self.inside, self.skin = r < 0.7 * self.radius, r < self.radius, r > 1.5 * self.radius
        self.mask = disk_mask((n, n), pitch, self.radius)[:, 0]
        self._cams: dict = {}

    def mc_linear(self, reflectance):
        """Linear sRGB ``(1, 3, n, n)`` of an MC reflectance image through :attr:`mc_cam` (negatives clipped)."""
        return self.mc_cam.linear(reflectance.clamp_min(0))

    def camera(self, grid, dtype):
        """The bench camera on a named grid at the scene's size (cached)."""
        k = (grid, dtype)
        if k not in self._cams:
            self._cams[k] = bench_camera(grid, dtype, self.fov, self.n, self.device)
        return self._cams[k]

    def scope(self, solver, grid, dtype, skip="all", contact_plate=None, **options):
        """The :data:`MC_DEVICE` dermatoscope (optionally under a contact plate, a dict of
        :class:`~skinoptics.imaging.ContactPlate` fields) on a named grid, with a bench skip setting."""
        from ...imaging.dermatoscope import Dermatoscope

        rules, band = skip_setting(skip)
        device = dict(MC_DEVICE, contact_plate=contact_plate or False)
        return Dermatoscope.from_device(
            device, camera=self.camera(grid, dtype), method=solver, band_tolerance=band, skip=rules, **options
        )


class ErrorScene(ReferenceScene):
    """The validation scene at the reference's size, with the MC images in linear sRGB / CIELAB."""

    def __init__(self, ref_path, depths, device="cpu"):
        from ...imaging.colour import delta_e2000_linear_srgb, linear_srgb_to_lab_array
        from ...montecarlo.reference import load_mc_reference
        from ...tissue import load_phantom

        stored = load_mc_reference(ref_path)
        super().__init__(stored, load_phantom(stored["key"]["model"]), device)
        images = self.images
        self.depths = [d for d in depths if d in images]
        if not self.depths:
            raise SkinOpticsError(f"MC reference {ref_path} holds none of the depths {depths}")
        self.mc = {}
        for d in self.depths:
            halves = images[d]
            lin_t = self.mc_linear(0.5 * (halves[0] + halves[1]))
            lin = lin_t[0].permute(1, 2, 0).numpy()
            hl = [self.mc_linear(h)[0].permute(1, 2, 0).numpy() for h in halves]
            noise = delta_e2000_linear_srgb(hl[0], hl[1])[self.inside] / math.sqrt(2.0)  # per-pixel MC noise, ΔE00
            noise_core = delta_e2000_linear_srgb(hl[0][self.core].mean(0), hl[1][self.core].mean(0)) / math.sqrt(2.0)
            self.mc[d] = dict(
                lin=lin,
                lin_t=lin_t,
                lab=linear_srgb_to_lab_array(lin),
                noise=float(np.percentile(noise, 95)),
                noise_core=float(noise_core),
            )
        self.converged: dict = {}
        self.labs: dict = {}  # config name -> {depth: CIELAB image}

    def render(self, cfg: BenchConfig, depth):
        """Linear sRGB ``(1, 3, H, W)`` float64 (CPU) of one configuration at one depth, by its own camera."""
        import torch

        dtype = getattr(torch, cfg.dtype)
        scope = self.scope(cfg.solver, cfg.grid, dtype, cfg.skip, compile=cfg.compiled)
        out = scope.render(
            self.model, {"lesion_mask": self.mask.to(dtype=dtype, device=self.device)}, lesion_depth_mm=depth
        )
        sync_device(self.device)
        return out.linear.to("cpu", torch.float64)

    def converged_lab(self, solver, depth):
        k = (solver, depth)
        if k not in self.converged:
            from ...imaging.colour import linear_srgb_to_lab_array

            lin = self.render(BenchConfig(solver, CONVERGED_GRID, "float64", "none"), depth)
            self.converged[k] = linear_srgb_to_lab_array(lin[0].permute(1, 2, 0).numpy())
        return self.converged[k]

    def errors(self, lin_t, depth, solver):
        from ...imaging.colour import delta_e2000_array, delta_e2000_linear_srgb, linear_srgb_to_lab_array
        from ..sweep import measure_lesion

        mc = self.mc[depth]
        lin = lin_t[0].permute(1, 2, 0).numpy()
        lab = linear_srgb_to_lab_array(lin)
        per_pixel = delta_e2000_array(lab, mc["lab"])[self.inside]
        self_px = (
            np.full(lab.shape[:-1], np.nan)
            if solver in REFERENCE_SOLVERS
            else delta_e2000_array(lab, self.converged_lab(solver, depth))
        )
        g_a = measure_lesion(lin_t, self.pitch, self.radius)["mean_grey"]
        g_m = measure_lesion(mc["lin_t"], self.pitch, self.radius)["mean_grey"]
        return dict(
            de_lesion=float(delta_e2000_linear_srgb(lin[self.core].mean(0), mc["lin"][self.core].mean(0))),
            de_pixel_mean=float(per_pixel.mean()),
            de_pixel_p95=float(np.percentile(per_pixel, 95)),
            mc_noise=mc["noise"],
            mc_noise_core=mc["noise_core"],
            grey_analytic=g_a,
            grey_mc=g_m,
            grey_err=g_a - g_m,
            de_self_p95=float(np.percentile(self_px, 95)),
            de_self_max=float(self_px.max()),
            self_pixels=self_px.ravel(),
        )


def error_rows(scene, configs, repeats, dev, machine, progress):
    from ...imaging.colour import delta_e2000_array, linear_srgb_to_lab_array

    per_depth, rows = [], []
    scene.render(configs[0], scene.depths[0])  # warm-up (first-call costs)
    for cfg in progress_bar(configs, progress, "configurations"):
        errs, times = [], []
        for _ in range(1 if cfg.solver in REFERENCE_SOLVERS else repeats):
            t0 = time.perf_counter()
            lins = {d: scene.render(cfg, d) for d in scene.depths}
            times.append(time.perf_counter() - t0)
        scene.labs[cfg.name] = {d: linear_srgb_to_lab_array(lins[d][0].permute(1, 2, 0).numpy()) for d in scene.depths}
        for d in scene.depths:
            e = scene.errors(lins[d], d, cfg.solver)
            errs.append(e)
            per_depth.append(
                dict(config=cfg.name, depth_um=round(d * 1000, 3), **{k: v for k, v in e.items() if k != "self_pixels"})
            )
        n_wl = int(grid_nodes(cfg.grid)[0].numel())
        self_px = np.concatenate([e["self_pixels"] for e in errs])
        het = float("nan") if cfg.solver in REFERENCE_SOLVERS else het_seconds(cfg, scene.device, min(repeats, 2))
        row = dict(
            config=cfg.name,
            solver=cfg.solver,
            grid=cfg.grid,
            grid_kind=cfg.grid[0],
            n_wl=n_wl,
            dtype=cfg.dtype,
            skip=cfg.skip,
            compiled=cfg.compiled,
            seconds_het=het,
            seconds=float(np.median(times)),
            images=len(scene.depths),
            pixels=scene.n**2,
            de_lesion_mean=float(np.mean([e["de_lesion"] for e in errs])),
            de_lesion_max=float(np.max([e["de_lesion"] for e in errs])),
            de_pixel_p95_max=float(np.max([e["de_pixel_p95"] for e in errs])),
            mc_noise_mean=float(np.mean([e["mc_noise"] for e in errs])),
            mc_noise_core_mean=float(np.mean([e["mc_noise_core"] for e in errs])),
            grey_abs_err_mean=float(np.mean([abs(e["grey_err"]) for e in errs])),
            de_self=float(np.percentile(self_px, 95)),
            de_self_max=float(self_px.max()),
            **dev.get(cfg.solver, dict(dev_median=float("nan"), dev_p95=float("nan"))),
            **machine,
        )
        if cfg.skip != "all":  # what the rule(s) change: largest ΔE00 against the same configuration, rules all on
            ref = scene.labs.get(replace(cfg, skip="all").name)
            row["de_vs_skip_all_max"] = (
                float("nan")
                if ref is None
                else float(max(delta_e2000_array(scene.labs[cfg.name][d], ref[d]).max() for d in scene.depths))
            )
        rows.append(row)
        if progress:
            progress_write(
                f"  {cfg.name:<44} {row['seconds_het'] * 1000:8.1f} ms {HET_SIZE}² "
                f"{row['seconds'] * 1000:6.1f} ms 4×24²  ΔE00 vs MC {row['de_lesion_mean']:.2f} "
                f"(max {row['de_lesion_max']:.2f})  grey {row['grey_abs_err_mean']:.2f}  "
                f"self p95 {row['de_self']:.3f}"
            )
    return rows, per_depth


def het_seconds(cfg: BenchConfig, device, repeats: int) -> float:
    """Median wall time [s] of one forward render of the heterogeneous :data:`HET_SIZE`² scene (per-pixel costs
    dominate there, unlike in the 24² validation scene that the skip rules collapse)."""
    import torch

    from ...imaging.dermatoscope import Dermatoscope

    model, cam, maps = het_scene(HET_SIZE, cfg.grid, cfg.dtype, device)
    skip, band = skip_setting(cfg.skip)
    scope = Dermatoscope.from_device(
        BENCH_DEVICE, camera=cam, method=cfg.solver, band_tolerance=band, skip=skip, compile=cfg.compiled
    )
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        with torch.no_grad():
            scope.render(model, maps, lesion_depth_mm=0.1)
        sync_device(device)
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def skip_rule_rows(scene, solver, grid, dtype, n, machine, progress):
    """Each skip rule off alone on the validation scene at ``n``² (uniform skin + the lesion disk), deepest depth:
    time and the largest ΔE00 against the all-off render."""
    import torch

    from ...imaging import disk_mask
    from ...imaging.colour import delta_e2000_array, linear_srgb_to_lab_array
    from ...imaging.dermatoscope import Dermatoscope

    dt = getattr(torch, dtype)
    cam = bench_camera(grid, dt, scene.fov, n, scene.device)
    mask = disk_mask((n, n), cam.pixel_pitch_mm, scene.radius)[:, 0].to(dtype=dt, device=scene.device)
    out, ref = [], None
    warm = Dermatoscope.from_device(BENCH_DEVICE, camera=cam, method=solver)
    warm.render(scene.model, {"lesion_mask": mask}, lesion_depth_mm=scene.depths[-1])
    for skip in ("none", "all") + tuple(f"no-{r}" for r in SKIP_RULES):
        rules, band = skip_setting(skip)
        scope = Dermatoscope.from_device(MC_DEVICE, camera=cam, method=solver, band_tolerance=band, skip=rules)
        ts = []
        while not ts or (len(ts) < 2 and ts[0] < 1.0):  # fast rows: the better of two
            t0 = time.perf_counter()
            res = scope.render(scene.model, {"lesion_mask": mask}, lesion_depth_mm=scene.depths[-1])
            sync_device(scene.device)
            ts.append(time.perf_counter() - t0)
        sec = min(ts)
        lab = linear_srgb_to_lab_array(res.linear[0].permute(1, 2, 0).to("cpu", torch.float64).numpy())
        if ref is None:
            ref = lab
        st = res.stats["with_lesion"]
        row = dict(
            solver=solver,
            grid=grid,
            dtype=dtype,
            size=f"{n}x{n}",
            skip=skip,
            seconds=sec,
            de_vs_all_off_max=float(delta_e2000_array(lab, ref).max()),
            columns_solved=st.get("columns_solved"),
            slabs_solved=st.get("slabs_solved"),
            slabs=st.get("slabs"),
            wavelengths_solved=res.stats.get("wavelengths_solved"),
            **machine,
        )
        out.append(row)
        if progress:
            progress_write(
                f"  skip-{skip:<16} {n}²  {sec:7.3f} s  max ΔE00 vs all off {row['de_vs_all_off_max']:.2e}"
                f"  columns {row['columns_solved']}  slabs {row['slabs_solved']}/{row['slabs']}  "
                f"λ {row['wavelengths_solved']}"
            )
    return out


def het_scene(n, grid, dtype, device):
    import torch

    from ...imaging import disk_mask
    from ...tissue import load_phantom

    dt = getattr(torch, dtype)
    cam = bench_camera(grid, dt, 6.0, n, device)
    g = torch.Generator().manual_seed(0)
    u = lambda lo, hi: (lo + (hi - lo) * torch.rand(1, n, n, generator=g, dtype=torch.float64)).to(  # noqa: E731
        dtype=dt, device=device
    )
    maps = {
        "epidermal_melanin": u(0.005, 0.05),
        "blood": u(0.005, 0.05),
        "so2": u(0.5, 0.95),
        "lesion_mask": disk_mask((n, n), cam.pixel_pitch_mm, 1.5)[:, 0].to(dtype=dt, device=device),
    }
    return load_phantom("vct-derma-model2"), cam, maps
