"""``skinoptics bench``: run time against error of the analytic forward configurations (issue 8).

A configuration is *solver × spectral grid × dtype × skip rules × eager/compiled*
(:class:`BenchConfig`, named e.g. ``km-calibrated/c6/float64/skip-all``).

Spectral grids (all over 400–700 nm):

- ``u<n>``: n uniform wavelengths, the camera integrates with the trapezoidal rule on them (the camera curves are
  sampled at the n wavelengths);
- ``p<n>``: n uniform wavelengths, camera-matched *projected* quadrature (the reflectance is interpolated linearly
  between the nodes and integrated against the 1 nm camera curves, :class:`skinoptics.imaging.Camera`);
- ``c<n>``: n nodes at quantiles of the camera's white signal (:func:`skinoptics.imaging.camera_matched_wavelengths`)
  with the projected quadrature.

Skip rules: ``all`` (every rule on, the default of :class:`skinoptics.imaging.Dermatoscope`), ``none`` (every rule
off, ``band_tolerance=0``), or ``no-<rule>`` with one rule off: ``unique_columns``, ``constant_maps``, ``zero_slabs``,
``substrate`` (:class:`skinoptics.imaging.SkipRules`) or ``band`` (negligible wavelengths).

Error side (the image-validation scene of :mod:`skinoptics.experiments.validate_images`: Model 2, 6 mm field of
view, 24² pixels, 1.5 mm lesion at 4 depths, cross-polarised). Each configuration renders the 4 images with its own
camera and is compared with

1. the cached Monte Carlo images ``skinoptics/data/mc_images_ref.pt`` (200 000 photons per depth, 8 wavelengths;
   their colour is taken with the projected quadrature on those 8 wavelengths, the best estimate of the MC's
   continuous-spectrum colour):

   - ``de_lesion``: CIEDE2000 (D65) of the lesion-core (r < 0.7 R) mean colour, analytic vs MC;
   - ``de_pixel_p95``: p95 of the per-pixel ΔE00 over the lesion (r < R), with ``mc_noise`` the p95 of the
     per-pixel ΔE00 between the two independent MC halves / √2 (the noise floor of that statistic);
   - ``grey_err``: mean grey value [0–255] of the lesion crop (:func:`skinoptics.experiments.sweep.measure_lesion`),
     analytic minus MC;
   - ``dev_median`` / ``dev_p95``: relative 1-D Rd error of the solver on the external MCML dev set, read from
     ``benchmarks/solvers_accuracy.json`` (not re-measured here);

2. the *converged* render of the same solver: 301 wavelengths (1 nm), float64, every skip rule off. ``de_self`` is
   the p95 over all pixels and depths of the per-pixel ΔE00 against it: the numerical error the configuration adds
   (spectral sampling, dtype, skip rules, compilation), separate from the solver's physics error. The MC reference
   cannot resolve this part: its own lesion-core colour noise is about 1.8 ΔE00.

Speed side: per configuration, the wall time [s] of the 4 validation images (median of 3; 24² images, which the
skip rules collapse to a few columns) and of one 64² heterogeneous image (``seconds_het``, median of 2: random
per-pixel melanin, blood, SO2 plus the lesion disk, so the unique-column rule cannot collapse it; per-pixel costs
dominate from this size up, so this time ranks the configurations); the skip rules one at a time on the validation
scene at 256²; a scaling run of each solver at 64²…1024² on the heterogeneous scene, forward and forward+backward,
one fresh subprocess per solver and mode reporting its peak resident memory (VmHWM); and eager against compiled in
one subprocess. The
MC time is a fresh short MC run timed in the same bench run, extrapolated linearly in photons to the reference's
4 × 200 000 photons.

All CPU timings use one torch thread. ``--device cuda`` runs the same benchmark on a GPU (not yet run: no GPU was
available to this project when it was written).
"""

from __future__ import annotations

import csv
import datetime
import json
import math
import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path

import numpy as np

from ..errors import SkinOpticsError, ValidationError

__all__ = ["run_bench", "add_parser", "run", "machine_info", "BenchConfig", "grid_nodes", "skip_setting",
           "pareto_front"]

REPO = Path(__file__).resolve().parents[2]
#: Cached Monte Carlo reference images, shipped as package data (``skinoptics/data``) so an installed wheel has it.
MC_REF = Path(str(resources.files("skinoptics.data").joinpath("mc_images_ref.pt")))
DEFAULT_OUT = REPO / "benchmarks" / "bench_results"
SOLVERS = ("km", "km-calibrated", "diffusion")
#: Reference solvers: compared with MC on the 24² validation scene only (too slow for images: adding-doubling
#: needs minutes for a 64² heterogeneous image), so they are neither timed on larger images nor recommended.
REFERENCE_SOLVERS = ("adding-doubling",)
REFERENCE_GRIDS = ("u16", "c12")
DEV_KEYS = {"km": "KM, Star mapping", "km-calibrated": "KM, calibrated mapping",
            "diffusion": "δ-P1 diffusion, Fresnel steps"}
REF_DEPTHS_MM = (0.0258, 0.0858, 0.1458, 0.2858)
REF_PHOTONS = 200_000
SPECTRAL_RANGE_NM = (400.0, 700.0)
#: The converged spectral grid (1 nm) of the self-reference render.
CONVERGED_GRID = "u301"
#: Grids of the default run.
GRIDS = ("u3", "u4", "u8", "u12", "u16", "u31", "u81", "p3", "p4", "p8", "p12", "p16", "c3", "c4", "c8", "c12")
#: Grid and dtype of the scaling rows (the MC reference's grid; run time grows about linearly with the number of
#: wavelengths, which the ``seconds_het`` column of the error table shows for every grid).
SCALING_GRID, SCALING_DTYPE = "u8", "float64"
#: Side [px] of the heterogeneous image every error configuration is also timed on.
HET_SIZE = 64
#: Default per-row time budget [s] of the scaling run (``--full`` lifts it).
ROW_BUDGET_S = 100.0
SKIP_RULES = ("unique_columns", "constant_maps", "zero_slabs", "substrate", "band")
#: Negligible-wavelength threshold of the ``band`` rule (the Dermatoscope default).
BAND_TOLERANCE = 1e-4
#: A configuration's numerical error (``de_self``, ΔE00) must stay below this for it to be recommended: well under
#: the just-noticeable difference (about 1) and under the solvers' physics error against MC.
SELF_TOLERANCE = 0.5


def machine_info(threads: int = 1, device: str = "cpu") -> dict:
    """CPU model, logical cores, torch threads, torch/python versions, device and GPU (if any), UTC date."""
    import torch

    cpu = platform.processor() or "unknown"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "none"
    return dict(cpu=cpu, logical_cores=os.cpu_count(), torch_threads=threads, torch=torch.__version__,
                cuda=torch.version.cuda or "none", python=platform.python_version(), device=device, gpu=gpu,
                date_utc=datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M:%S"))


# ------------------------------------------------------------------------------------------- configurations
@dataclass(frozen=True)
class BenchConfig:
    """One forward configuration (see the module docstring for the grid and skip names)."""

    solver: str
    grid: str = "u8"
    dtype: str = "float64"
    skip: str = "all"
    compiled: bool = False

    @property
    def name(self) -> str:
        return f"{self.solver}/{self.grid}/{self.dtype}/skip-{self.skip}" + ("/compiled" if self.compiled else "")


def grid_nodes(grid: str, dtype=None):
    """``(wavelengths [nm] (L,), quadrature, spectral_range_nm or None)`` of a grid name ``u<n>``, ``p<n>``, ``c<n>``."""
    import torch

    from ..imaging import camera_matched_wavelengths

    dtype = dtype or torch.float64
    kind, n = grid[:1], grid[1:]
    if kind not in "upc" or not n.isdigit() or int(n) < (1 if kind == "u" else 2):
        raise ValidationError("grid", grid, "u<n> (n >= 1), p<n> or c<n> (n >= 2)", source="skinoptics bench")
    n = int(n)
    if kind == "c":
        return camera_matched_wavelengths(n, spectral_range_nm=SPECTRAL_RANGE_NM, dtype=dtype), "projected", \
            SPECTRAL_RANGE_NM
    wl = torch.linspace(*SPECTRAL_RANGE_NM, n, dtype=dtype) if n > 1 else torch.tensor([550.0], dtype=dtype)
    return (wl, "trapezoid", None) if kind == "u" else (wl, "projected", SPECTRAL_RANGE_NM)


def skip_setting(skip: str):
    """``(SkipRules, band_tolerance)`` of a skip name: ``all``, ``none`` or ``no-<rule>``."""
    from ..imaging import SkipRules

    if skip == "all":
        return SkipRules(), BAND_TOLERANCE
    if skip == "none":
        return SkipRules.none(), 0.0
    rule = skip[3:] if skip.startswith("no-") else None
    if rule == "band":
        return SkipRules(), 0.0
    if rule in SKIP_RULES:
        return replace(SkipRules(), **{rule: False}), BAND_TOLERANCE
    raise ValidationError("skip", skip, "'all', 'none' or 'no-<rule>' with <rule> in " + ", ".join(SKIP_RULES),
                          source="skinoptics bench")


def _camera(grid, dtype, fov, n, device):
    from ..imaging import Camera, CameraGeometry

    wl, quad, rng = grid_nodes(grid, dtype)
    return Camera(wl.to(device), response="linear", colour_correction=True, quadrature=quad, spectral_range_nm=rng,
                  geometry=CameraGeometry(fov, (n, n)))


def _sync(device):
    import torch

    if str(device).startswith("cuda"):
        torch.cuda.synchronize()


# ------------------------------------------------------------------------------------------- error side
def _dev_errors(path: Path) -> dict:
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


class _Scene:
    """The validation scene at the reference's size, with the MC images in linear sRGB / CIELAB."""

    def __init__(self, ref_path, depths, device="cpu"):
        import torch

        from ..imaging import Camera, CameraGeometry, disk_mask
        from ..tissue import load_phantom
        from .validate_images import _de, _lab

        stored = torch.load(ref_path)
        key, images = stored["key"], stored["images"]
        self.key, self.device = key, device
        self.model = load_phantom(key["model"])
        ref_wl = torch.tensor(key["wl"], dtype=torch.float64)
        n = key["px"]
        self.n, self.fov, self.radius = n, key["fov"], key["r"]
        self.mc_cam = Camera(ref_wl, response="linear", colour_correction=True, quadrature="projected",
                             spectral_range_nm=SPECTRAL_RANGE_NM, geometry=CameraGeometry(self.fov, (n, n)))
        pitch = self.pitch = self.mc_cam.pixel_pitch_mm
        yy, xx = np.mgrid[0:n, 0:n]
        r = np.hypot((xx + 0.5 - n / 2) * pitch, (yy + 0.5 - n / 2) * pitch)
        self.core, self.inside = r < 0.7 * self.radius, r < self.radius
        self.mask = disk_mask((n, n), pitch, self.radius)[:, 0]
        self.depths = [d for d in depths if d in images]
        if not self.depths:
            raise SkinOpticsError(f"MC reference {ref_path} holds none of the depths {depths}")
        self._cams: dict = {}
        self.mc = {}
        for d in self.depths:
            halves = images[d]
            lin_t = self.mc_cam.linear((0.5 * (halves[0] + halves[1])).clamp_min(0))
            lin = lin_t[0].permute(1, 2, 0).numpy()
            hl = [self.mc_cam.linear(h.clamp_min(0))[0].permute(1, 2, 0).numpy() for h in halves]
            noise = _de(_lab(hl[0]), _lab(hl[1]))[self.inside] / math.sqrt(2.0)  # per-pixel MC noise, ΔE00
            noise_core = _de(_lab(hl[0][self.core].mean(0)), _lab(hl[1][self.core].mean(0))) / math.sqrt(2.0)
            self.mc[d] = dict(lin=lin, lin_t=lin_t, lab=_lab(lin), noise=float(np.percentile(noise, 95)),
                              noise_core=float(noise_core))
        self.converged: dict = {}
        self.labs: dict = {}  # config name -> {depth: CIELAB image}

    def camera(self, grid, dtype):
        k = (grid, dtype)
        if k not in self._cams:
            self._cams[k] = _camera(grid, dtype, self.fov, self.n, self.device)
        return self._cams[k]

    def render(self, cfg: BenchConfig, depth):
        """Linear sRGB ``(1, 3, H, W)`` float64 (CPU) of one configuration at one depth, by its own camera."""
        import torch

        from ..imaging import Dermatoscope

        dtype = getattr(torch, cfg.dtype)
        skip, band = skip_setting(cfg.skip)
        scope = Dermatoscope(self.camera(cfg.grid, dtype), method=cfg.solver, lateral=True, polarised=True,
                             extinction_ratio=0.0, band_tolerance=band, skip=skip, compile=cfg.compiled)
        out = scope.render(self.model, {"lesion_mask": self.mask.to(dtype=dtype, device=self.device)},
                           lesion_depth_mm=depth)
        _sync(self.device)
        return out.linear.to("cpu", torch.float64)

    def converged_lab(self, solver, depth):
        k = (solver, depth)
        if k not in self.converged:
            from .validate_images import _lab

            lin = self.render(BenchConfig(solver, CONVERGED_GRID, "float64", "none"), depth)
            self.converged[k] = _lab(lin[0].permute(1, 2, 0).numpy())
        return self.converged[k]

    def errors(self, lin_t, depth, solver):
        from .sweep import measure_lesion
        from .validate_images import _de, _lab

        mc = self.mc[depth]
        lin = lin_t[0].permute(1, 2, 0).numpy()
        lab = _lab(lin)
        per_pixel = _de(lab, mc["lab"])[self.inside]
        self_px = np.full(lab.shape[:-1], np.nan) if solver in REFERENCE_SOLVERS else \
            _de(lab, self.converged_lab(solver, depth))
        g_a = measure_lesion(lin_t, self.pitch, self.radius)["mean_grey"]
        g_m = measure_lesion(mc["lin_t"], self.pitch, self.radius)["mean_grey"]
        return dict(de_lesion=float(_de(_lab(lin[self.core].mean(0)), _lab(mc["lin"][self.core].mean(0)))),
                    de_pixel_mean=float(per_pixel.mean()), de_pixel_p95=float(np.percentile(per_pixel, 95)),
                    mc_noise=mc["noise"], mc_noise_core=mc["noise_core"], grey_analytic=g_a, grey_mc=g_m,
                    grey_err=g_a - g_m, de_self_p95=float(np.percentile(self_px, 95)),
                    de_self_max=float(self_px.max()), self_pixels=self_px.ravel())


def _error_rows(scene, configs, repeats, dev, machine, progress):
    from .validate_images import _de, _lab

    per_depth, rows = [], []
    scene.render(configs[0], scene.depths[0])  # warm-up (first-call costs)
    for cfg in _bar(configs, progress, "configurations"):
        errs, times = [], []
        for _ in range(1 if cfg.solver in REFERENCE_SOLVERS else repeats):
            t0 = time.perf_counter()
            lins = {d: scene.render(cfg, d) for d in scene.depths}
            times.append(time.perf_counter() - t0)
        scene.labs[cfg.name] = {d: _lab(lins[d][0].permute(1, 2, 0).numpy()) for d in scene.depths}
        for d in scene.depths:
            e = scene.errors(lins[d], d, cfg.solver)
            errs.append(e)
            per_depth.append(dict(config=cfg.name, depth_um=round(d * 1000, 3),
                                  **{k: v for k, v in e.items() if k != "self_pixels"}))
        n_wl = int(grid_nodes(cfg.grid)[0].numel())
        self_px = np.concatenate([e["self_pixels"] for e in errs])
        het = float("nan") if cfg.solver in REFERENCE_SOLVERS else _het_seconds(cfg, scene.device, min(repeats, 2))
        row = dict(config=cfg.name, solver=cfg.solver, grid=cfg.grid, grid_kind=cfg.grid[0], n_wl=n_wl,
                   dtype=cfg.dtype, skip=cfg.skip, compiled=cfg.compiled,
                   seconds_het=het, seconds=float(np.median(times)), images=len(scene.depths),
                   pixels=scene.n ** 2,
                   de_lesion_mean=float(np.mean([e["de_lesion"] for e in errs])),
                   de_lesion_max=float(np.max([e["de_lesion"] for e in errs])),
                   de_pixel_p95_max=float(np.max([e["de_pixel_p95"] for e in errs])),
                   mc_noise_mean=float(np.mean([e["mc_noise"] for e in errs])),
                   mc_noise_core_mean=float(np.mean([e["mc_noise_core"] for e in errs])),
                   grey_abs_err_mean=float(np.mean([abs(e["grey_err"]) for e in errs])),
                   de_self=float(np.percentile(self_px, 95)), de_self_max=float(self_px.max()),
                   **dev.get(cfg.solver, dict(dev_median=float("nan"), dev_p95=float("nan"))), **machine)
        if cfg.skip != "all":  # what the rule(s) change: largest ΔE00 against the same configuration, rules all on
            ref = scene.labs.get(replace(cfg, skip="all").name)
            row["de_vs_skip_all_max"] = float(max(_de(scene.labs[cfg.name][d], ref[d]).max() for d in scene.depths)) \
                if ref is not None else float("nan")
        rows.append(row)
        if progress:
            _bar_write(f"  {cfg.name:<44} {row['seconds_het'] * 1000:8.1f} ms {HET_SIZE}² "
                       f"{row['seconds'] * 1000:6.1f} ms 4×24²  ΔE00 vs MC {row['de_lesion_mean']:.2f} "
                       f"(max {row['de_lesion_max']:.2f})  grey {row['grey_abs_err_mean']:.2f}  "
                       f"self p95 {row['de_self']:.3f}")
    return rows, per_depth


def _het_seconds(cfg: BenchConfig, device, repeats: int) -> float:
    """Median wall time [s] of one forward render of the heterogeneous :data:`HET_SIZE`² scene (per-pixel costs
    dominate there, unlike in the 24² validation scene that the skip rules collapse)."""
    import torch

    from ..imaging import Dermatoscope

    model, cam, maps = _het_scene(HET_SIZE, cfg.grid, cfg.dtype, device)
    skip, band = skip_setting(cfg.skip)
    scope = Dermatoscope(cam, method=cfg.solver, band_tolerance=band, skip=skip, compile=cfg.compiled)
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        with torch.no_grad():
            scope.render(model, maps, lesion_depth_mm=0.1)
        _sync(device)
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def _bar(items, progress, desc):
    if not progress:
        return items
    from tqdm.auto import tqdm

    return tqdm(items, desc=desc, leave=False)


def _bar_write(text):
    from tqdm.auto import tqdm

    tqdm.write(text)


def pareto_front(rows, x="seconds", y="de_lesion_mean") -> list[int]:
    """Indices of the non-dominated rows (lower ``x`` and lower ``y`` are better; rows with a NaN are left out)."""
    front = []
    rows = [r if math.isfinite(r[x]) and math.isfinite(r[y]) else dict(r, **{x: math.inf, y: math.inf}) for r in rows]
    for i, a in enumerate(rows):
        if not math.isfinite(a[x]):
            continue
        dominated = any((b[x] <= a[x] and b[y] <= a[y]) and (b[x] < a[x] or b[y] < a[y])
                        for j, b in enumerate(rows) if j != i)
        if not dominated:
            front.append(i)
    return front


def _skip_rows_large(scene, solver, grid, dtype, n, machine, progress):
    """Each skip rule off alone on the validation scene at ``n``² (uniform skin + the lesion disk), deepest depth:
    time and the largest ΔE00 against the all-off render."""
    import torch

    from ..imaging import Dermatoscope, disk_mask
    from .validate_images import _de, _lab

    dt = getattr(torch, dtype)
    cam = _camera(grid, dt, scene.fov, n, scene.device)
    mask = disk_mask((n, n), cam.pixel_pitch_mm, scene.radius)[:, 0].to(dtype=dt, device=scene.device)
    out, ref = [], None
    Dermatoscope(cam, method=solver).render(scene.model, {"lesion_mask": mask}, lesion_depth_mm=scene.depths[-1])
    for skip in ("none", "all") + tuple(f"no-{r}" for r in SKIP_RULES):
        rules, band = skip_setting(skip)
        scope = Dermatoscope(cam, method=solver, extinction_ratio=0.0, band_tolerance=band, skip=rules)
        ts = []
        while not ts or (len(ts) < 2 and ts[0] < 1.0):  # fast rows: the better of two
            t0 = time.perf_counter()
            res = scope.render(scene.model, {"lesion_mask": mask}, lesion_depth_mm=scene.depths[-1])
            _sync(scene.device)
            ts.append(time.perf_counter() - t0)
        sec = min(ts)
        lab = _lab(res.linear[0].permute(1, 2, 0).to("cpu", torch.float64).numpy())
        if ref is None:
            ref = lab
        st = res.stats["with_lesion"]
        row = dict(solver=solver, grid=grid, dtype=dtype, size=f"{n}x{n}", skip=skip, seconds=sec,
                   de_vs_all_off_max=float(_de(lab, ref).max()), columns_solved=st.get("columns_solved"),
                   slabs_solved=st.get("slabs_solved"), slabs=st.get("slabs"),
                   wavelengths_solved=res.stats.get("wavelengths_solved"), **machine)
        out.append(row)
        if progress:
            _bar_write(f"  skip-{skip:<16} {n}²  {sec:7.3f} s  max ΔE00 vs all off {row['de_vs_all_off_max']:.2e}"
                       f"  columns {row['columns_solved']}  slabs {row['slabs_solved']}/{row['slabs']}  "
                       f"λ {row['wavelengths_solved']}")
    return out


# ------------------------------------------------------------------------------------------- speed side
def _het_scene(n, grid, dtype, device):
    import torch

    from ..imaging import disk_mask
    from ..tissue import load_phantom

    dt = getattr(torch, dtype)
    cam = _camera(grid, dt, 6.0, n, device)
    g = torch.Generator().manual_seed(0)
    u = lambda lo, hi: (lo + (hi - lo) * torch.rand(1, n, n, generator=g, dtype=torch.float64)).to(  # noqa: E731
        dtype=dt, device=device)
    maps = {"epidermal_melanin": u(0.005, 0.05), "blood": u(0.005, 0.05), "so2": u(0.5, 0.95),
            "lesion_mask": disk_mask((n, n), cam.pixel_pitch_mm, 1.5)[:, 0].to(dtype=dt, device=device)}
    return load_phantom("vct-derma-model2"), cam, maps


def _peak_mb(device) -> float:
    import torch

    if str(device).startswith("cuda"):
        return torch.cuda.max_memory_allocated() / 2**20
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def _timing_child(cfg: dict) -> list[dict]:
    """Run in a fresh process: time the heterogeneous render of one solver and mode at increasing sizes; report
    wall time and peak memory [MB] per size. The peak is the process's high-water mark after that size (VmHWM; on a
    GPU the peak allocation of that size); as the sizes increase it is the size's own peak. A size whose predicted
    time (the previous size's, scaled by the pixel count) exceeds ``cfg["budget_s"]`` is skipped."""
    import torch

    from ..imaging import Dermatoscope

    torch.set_num_threads(1)
    device = cfg.get("device", "cpu")
    backward, budget, out, prev = cfg["backward"], cfg.get("budget_s"), [], None
    for n in cfg["sizes"]:
        if budget is not None and prev is not None and prev[1] * (n / prev[0]) ** 2 > budget:
            pred = prev[1] * (n / prev[0]) ** 2
            out.append(dict(n=n, seconds=float("nan"), peak_mb=float("nan"), finite=False,
                            skipped=f"predicted {pred:.0f} s > {budget:.0f} s budget (run with --full)"))
            continue
        model, cam, maps = _het_scene(n, cfg["grid"], cfg["dtype"], device)
        scope = Dermatoscope(cam, method=cfg["solver"])
        if str(device).startswith("cuda"):
            torch.cuda.reset_peak_memory_stats()
        times = []
        for _ in range(2 if n < 256 else 1):
            m = {k: (v.clone().requires_grad_() if backward and k != "lesion_mask" else v) for k, v in maps.items()}
            t0 = time.perf_counter()
            with torch.set_grad_enabled(backward):
                y = scope.render(model, m, lesion_depth_mm=0.1).linear
                if backward:
                    y.sum().backward()
            _sync(device)
            times.append(time.perf_counter() - t0)
        prev = (n, min(times))
        out.append(dict(n=n, seconds=float(min(times)), peak_mb=_peak_mb(device),
                        finite=bool(torch.isfinite(y).all())))
        del y, m
    return out


def _compile_child(cfg: dict) -> list[dict]:
    """Eager against compiled in one process, forward, at each size: the first compiled call (with compilation),
    the steady compiled time and the largest difference of the linear image."""
    import torch

    from ..imaging import Dermatoscope

    torch.set_num_threads(1)
    device = cfg.get("device", "cpu")
    out = []
    for n in cfg["sizes"]:
        model, cam, maps = _het_scene(n, cfg["grid"], cfg["dtype"], device)
        res = {}
        for label, comp in (("eager", False), ("first", True), ("compiled", True)):
            scope = Dermatoscope(cam, method=cfg["solver"], compile=comp)
            reps = 1 if label == "first" else cfg["repeats"]
            ts = []
            for _ in range(reps):
                t0 = time.perf_counter()
                with torch.no_grad():
                    y = scope.render(model, maps, lesion_depth_mm=0.1).linear
                _sync(device)
                ts.append(time.perf_counter() - t0)
            res[label] = (min(ts), y)
        diff = float((res["compiled"][1] - res["eager"][1]).abs().max())
        out.append(dict(size=f"{n}x{n}", pixels=n * n, eager_seconds=res["eager"][0],
                        first_compiled_seconds=res["first"][0], compiled_seconds=res["compiled"][0],
                        speedup=res["eager"][0] / res["compiled"][0], max_abs_diff_linear=diff))
    return out


def _run_child(func: str, cfg: dict, timeout: float):
    code = (f"import json,sys; from skinoptics.experiments.bench import {func}; "
            f"print('@@' + json.dumps({func}(json.loads(sys.argv[1]))))")
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    try:
        p = subprocess.run([sys.executable, "-c", code, json.dumps(cfg)], capture_output=True, text=True, env=env,
                           timeout=timeout)
    except subprocess.TimeoutExpired:
        return None, f"timed out after {timeout:.0f} s"
    line = [ln for ln in p.stdout.splitlines() if ln.startswith("@@")]
    if p.returncode != 0 or not line:
        return None, (p.stderr.strip().splitlines() or ["?"])[-1][:200]
    return json.loads(line[0][2:]), None


def _timing_rows(plan, grid, dtype, machine, device, budget_s, progress):
    """``plan``: (solver, sizes, backward) in order; one fresh subprocess per entry (:func:`_timing_child`)."""
    rows = []
    for solver, sizes, backward in plan:
        mode = "forward+backward" if backward else "forward"
        cfg = dict(solver=solver, sizes=list(sizes), grid=grid, dtype=dtype, backward=backward, device=device,
                   budget_s=budget_s)
        res, err = _run_child("_timing_child", cfg, 3600)
        if res is None:
            res = [dict(n=n, seconds=float("nan"), peak_mb=float("nan"), finite=False, error=err) for n in sizes]
        for r in res:
            n = r.pop("n")
            rows.append(dict(solver=solver, pixels=n * n, size=f"{n}x{n}", grid=grid, dtype=dtype, mode=mode, **r,
                             **machine))
            if progress:
                t = f"{r['seconds']:8.3f} s  peak {r['peak_mb']:7.0f} MB" if math.isfinite(r["seconds"]) else \
                    r.get("skipped", r.get("error", "failed"))
                _bar_write(f"  {solver:<14} {n:>4}²  {mode:<17} {t}")
    return rows


def _mc_timing(scene, photons):
    """Fresh short MC run of the scene at the deepest reference depth; returns its time per photon."""
    import torch

    from ..montecarlo import Cylinder, ImageGrid, simulate

    d = scene.depths[-1]
    wl = torch.tensor(scene.key["wl"], dtype=torch.float64)
    bg = scene.model.optical_properties(wl)
    les = scene.model.lesion_properties(wl)
    cyl = Cylinder(radius_mm=scene.radius, top_mm=d, thickness_mm=scene.model.lesion.thickness_mm,
                   mua=les.mua[:, 0], mus=les.mus[:, 0], g=les.g[:, 0], n=les.n[:, 0])
    t0 = time.perf_counter()
    res = simulate(bg, photons, seed=123, source="wide", inclusion=cyl, image=ImageGrid(scene.fov, scene.n),
                   footprint_mm=scene.fov + 4.0, progress=False, num_threads=1)
    wall = time.perf_counter() - t0
    return dict(mc_fresh_photons=photons, mc_fresh_seconds=wall, mc_fresh_elapsed_s=float(res.elapsed_s),
                mc_seconds_per_photon=wall / photons)


# ------------------------------------------------------------------------------------------- outputs
def _write_csv(path, rows):
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)


COLOURS = {"km": "tab:blue", "km-calibrated": "tab:green", "diffusion": "tab:red"}
MARKERS = {"u": "o", "p": "s", "c": "D"}


def _plots(out, rows, front, front_self, timing, rec):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(13, 5.2))
    for ax, ykey, fr, ylabel in (
            (axes[0], "de_lesion_mean", front, "ΔE00 lesion-core colour vs MC (mean of 4 depths)"),
            (axes[1], "de_self", front_self, "numerical error: p95 per-pixel ΔE00 vs converged render")):
        for i, r in enumerate(rows):
            ax.scatter(r["seconds_het"], max(r[ykey], 1e-4), c=COLOURS.get(r["solver"], "k"),
                       marker=MARKERS.get(r["grid_kind"], "o"), s=14 + 3 * min(r["n_wl"], 31),
                       alpha=0.9 if r["dtype"] == "float64" else 0.35, edgecolors="k" if i in fr else "none",
                       linewidths=1.2)
        pts = sorted((rows[i] for i in fr), key=lambda r: r["seconds_het"])
        ax.plot([r["seconds_het"] for r in pts], [max(r[ykey], 1e-4) for r in pts], "k--", lw=0.8, label="Pareto front")
        for r in pts:
            ax.annotate(r["config"].replace("/skip-", " s-"), (r["seconds_het"], max(r[ykey], 1e-4)), fontsize=5.5,
                        xytext=(3, 3), textcoords="offset points")
        ax.scatter([rec["seconds_het"]], [max(rec[ykey], 1e-4)], marker="*", s=220, c="gold", edgecolors="k",
                   zorder=5, label=f"recommended: {rec['config']}")
        ax.set_xscale("log")
        ax.set_xlabel(f"wall time of one {HET_SIZE}² heterogeneous image [s] (1 thread, log)")
        ax.set_ylabel(ylabel, fontsize=8)
    axes[0].axhline(np.mean([r["mc_noise_core_mean"] for r in rows]), color="grey", lw=0.8, ls=":",
                    label="MC noise of the lesion-core mean colour")
    axes[1].set_yscale("log")
    axes[1].axhline(SELF_TOLERANCE, color="grey", lw=0.8, ls=":", label=f"tolerance {SELF_TOLERANCE}")
    for s, c in COLOURS.items():
        axes[0].scatter([], [], c=c, label=s)
    for k, m in MARKERS.items():
        axes[0].scatter([], [], c="w", edgecolors="k", marker=m,
                        label={"u": "uniform, trapezoid", "p": "uniform, projected", "c": "camera-matched"}[k])
    axes[0].legend(fontsize=6, loc="upper right")
    axes[1].legend(fontsize=6, loc="upper right")
    fig.suptitle("skinoptics bench: run time vs error (faint: float32; size: wavelengths; outlined: Pareto front)",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "pareto.png", dpi=130)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 5))
    for s in dict.fromkeys(r["solver"] for r in timing):
        for mode, ls in (("forward", "-"), ("forward+backward", "--")):
            pts = [(r["pixels"], r["seconds"]) for r in timing
                   if r["solver"] == s and r["mode"] == mode and math.isfinite(r["seconds"])]
            if pts:
                ax.plot(*zip(*pts), ls, marker="o", color=COLOURS.get(s, "k"), label=f"{s} {mode}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("pixels")
    ax.set_ylabel("wall time [s]")
    if timing:
        t = timing[0]
        ax.set_title(f"scaling: heterogeneous scene, grid {t['grid']}, {t['dtype']}, skip rules on, "
                     f"{t['device']}", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "scaling.png", dpi=120)
    plt.close(fig)


def _recommend(rows):
    """The recommended configuration and its solver.

    Solver: the lowest ΔE00 against MC among the float64, skip-all, eager rows on the finest grid (u81). Then, of
    that solver's float64 skip-all rows whose numerical error ``de_self`` is at most :data:`SELF_TOLERANCE`, the one
    with the fewest wavelengths (run time grows about linearly with them from 64² up; ties: the lower error); its
    float32 twin replaces it when that has the same error (within 0.01) and is faster. Counting wavelengths instead
    of ranking by the measured times keeps the choice stable between runs (the times of equal-size grids differ by
    less than the run-to-run noise).
    """
    base = [r for r in rows if r["skip"] == "all" and not r["compiled"] and r["solver"] not in REFERENCE_SOLVERS]
    cand = [r for r in base if r["grid"] == "u81" and r["dtype"] == "float64"] or base or rows
    solver = min(cand, key=lambda r: r["de_lesion_mean"])["solver"]
    mine = [r for r in base if r["solver"] == solver and r["dtype"] == "float64"] or \
        [r for r in rows if r["solver"] == solver]
    ok = [r for r in mine if r["de_self"] <= SELF_TOLERANCE] or [min(mine, key=lambda r: r["de_self"])]
    rec = min(ok, key=lambda r: (r["n_wl"], r["de_self"]))
    twin = next((r for r in base if r["config"] == rec["config"].replace("/float64/", "/float32/")), None)
    if twin is not None and abs(twin["de_self"] - rec["de_self"]) <= 0.01 and \
            twin["seconds_het"] < 0.9 * rec["seconds_het"]:  # faster by more than the run-to-run noise
        rec = twin
    return rec, solver


def _fmt_table(rows, cols):
    head = "| " + " | ".join(c for c, _ in cols) + " |"
    lines = [head, "|" + "---|" * len(cols)]
    for r in rows:
        lines.append("| " + " | ".join(f(r) for _, f in cols) + " |")
    return lines


def _summary(rows, front, front_self, skip_rows, timing, compiled, mc, machine, quick, rec, solver, ref_key,
             device, compile_error=None):
    n_img = rec["images"]
    p8 = next((r for r in rows if r["config"] == f"{solver}/p8/float64/skip-all"), None)
    mc_floor = "" if p8 is None else (
        f" The MC colour is taken with the projected quadrature on the MC's 8 uniform wavelengths (grid p8), whose "
        f"numerical error on this scene is {p8['de_self']:.2f} ΔE00 for {solver} (p95): every ΔE00 against MC "
        "carries up to about that much from the MC's own spectral sampling.")
    mc_ref_s = mc["mc_seconds_per_photon"] * REF_PHOTONS * n_img
    speedup = mc_ref_s / rec["seconds"]
    by = {r["config"]: r for r in rows}
    gpu = machine["gpu"] if device != "cpu" else f"{machine['gpu']} (CPU run; no GPU rows were made)"
    ms = lambda r: f"{r['seconds'] * 1000:.1f}"  # noqa: E731
    mh = lambda r: f"{r['seconds_het'] * 1000:.0f}"  # noqa: E731
    L = [f"# skinoptics bench{' (--quick)' if quick else ''}", "",
         f"Machine: {machine['cpu']}, {machine['logical_cores']} logical cores, torch {machine['torch']} on "
         f"{machine['torch_threads']} thread(s), device {device}, GPU: {gpu}, Python {machine['python']}, "
         f"{machine['date_utc']} UTC.", "",
         "Scene: the image-validation lesion (Model 2, 6 mm field, "
         f"{ref_key['px']}² px, lesion radius {ref_key['r']} mm, depths "
         f"{', '.join(f'{d * 1000:.1f}' for d in REF_DEPTHS_MM)} µm, cross-polarised), MC reference "
         f"`skinoptics/data/mc_images_ref.pt` ({ref_key['photons']} photons per depth, 8 wavelengths). Grid names: "
         "`u<n>` uniform + trapezoid, `p<n>` uniform + projected quadrature, `c<n>` camera-matched nodes + projected "
         "(see `skinoptics bench --help` / the module docstring).", "",
         "## Headline", "",
         f"Recommended default: **{rec['config']}** ({rec['n_wl']} wavelengths). Against the MC images: ΔE00 of the "
         f"lesion-core mean colour {rec['de_lesion_mean']:.2f} (mean of the depths; max {rec['de_lesion_max']:.2f}), "
         f"per-pixel p95 {rec['de_pixel_p95_max']:.2f} (MC per-pixel noise floor, p95: {rec['mc_noise_mean']:.2f}), "
         f"mean-grey error {rec['grey_abs_err_mean']:.2f}/255. Its numerical error against the converged "
         f"{solver} render (1 nm, float64, no skip rules): p95 ΔE00 {rec['de_self']:.3f} (max "
         f"{rec['de_self_max']:.3f}). The {n_img} validation images (24²) take {ms(rec)} ms; one {HET_SIZE}² heterogeneous "
         f"image {mh(rec)} ms.", "",
         f"Speed-up over MC: **{speedup:,.0f}×**, measured in this run: a fresh MC run of {mc['mc_fresh_photons']} "
         f"photons ({mc['mc_fresh_seconds']:.1f} s, 1 thread), extrapolated linearly to the reference's "
         f"{n_img} × {REF_PHOTONS} photons = {mc_ref_s:.0f} s, against {ms(rec)} ms.", "",
         f"Why: the solver {solver} has the lowest ΔE00 against MC at the finest grid (u81, float64); among its "
         f"grids this one needs the fewest wavelengths for a numerical error (p95 per-pixel ΔE00 against the "
         f"converged render) of at most {SELF_TOLERANCE}, well below a just-noticeable difference and below the "
         f"solver's own error against MC (run time grows about linearly with the wavelengths); float32 is taken where "
         f"it gives the same error more than 10 % faster. Caveats: the MC noise of the lesion-core mean colour is {rec['mc_noise_core_mean']:.2f} ΔE00 "
         "(two independent MC halves / √2, mean over depths), so the MC comparison ranks the solvers but cannot rank "
         f"spectral grids or dtypes; those are ranked by the numerical error. Speed is ranked by the time of one "
         f"{HET_SIZE}² heterogeneous image (per-pixel costs dominate from this size up; the 24² validation scene is "
         "collapsed by the skip rules to a few columns); times vary by ~10 % run to run." + mc_floor,
         ""]
    solvers = [s for s in dict.fromkeys(r["solver"] for r in rows) if s not in REFERENCE_SOLVERS]
    grids = list(dict.fromkeys(r["grid"] for r in rows if r["skip"] == "all" and r["dtype"] == "float64"
                               and r["solver"] not in REFERENCE_SOLVERS))
    L += [f"## Spectral sampling (float64, skip rules on): ΔE00 vs MC / numerical error p95 / {HET_SIZE}² time [ms]",
          "",
          "| grid | λ | " + " | ".join(solvers) + " |", "|---|---|" + "---|" * len(solvers)]
    for g in grids:
        cells = []
        for s in solvers:
            r = by.get(f"{s}/{g}/float64/skip-all")
            cells.append(f"{r['de_lesion_mean']:.2f} / {r['de_self']:.3f} / {mh(r)}" if r else "–")
        nwl = next(r["n_wl"] for r in rows if r["grid"] == g)
        L.append(f"| {g} | {nwl} | " + " | ".join(cells) + " |")
    L.append("")
    refs = [r for r in rows if r["solver"] in REFERENCE_SOLVERS]
    if refs:
        L += ["## Reference 1-D solver on the 24² validation scene (not timed on images: a 64² heterogeneous image "
              "takes minutes)", "",
              "Radiative transport by adding-doubling in each pixel column, with the same lateral-spread and camera "
              "model: its distance to MC bounds what a better 1-D solver alone could gain.", ""]
        L += _fmt_table(refs, [("config", lambda r: r["config"]), ("4×24² time [ms]", ms),
                               ("ΔE00 vs MC", lambda r: f"{r['de_lesion_mean']:.2f}"),
                               ("max", lambda r: f"{r['de_lesion_max']:.2f}"),
                               ("|grey err|", lambda r: f"{r['grey_abs_err_mean']:.2f}"),
                               (f"{solver} on the same grid", lambda r: (
                                   lambda t: f"{t['de_lesion_mean']:.2f}" if t else "–")(
                                   by.get(r["config"].replace(r["solver"], solver, 1))))])
        L.append("")
    f32 = [r for r in rows if r["dtype"] == "float32"]
    if f32:
        L += ["## float32 against float64 (skip rules on)", ""]
        L += _fmt_table(f32, [("config", lambda r: r["config"]), (f"{HET_SIZE}² time [ms]", mh),
                              ("float64 time [ms]", lambda r: mh(by[r["config"].replace("float32", "float64")])
                               if r["config"].replace("float32", "float64") in by else "–"),
                              ("ΔE00 vs MC", lambda r: f"{r['de_lesion_mean']:.2f}"),
                              ("numerical p95", lambda r: f"{r['de_self']:.3f}")])
        L.append("")
    sk = [r for r in rows if r["skip"] != "all"]
    if sk:
        L += ["## Skip rules at 24² (the validation scene, float64)", ""]
        L += _fmt_table(sk, [("config", lambda r: r["config"]), ("4×24² time [ms]", ms),
                             (f"{HET_SIZE}² time [ms]", mh),
                             ("ΔE00 vs MC", lambda r: f"{r['de_lesion_mean']:.2f}"),
                             ("max ΔE00 vs skip-all", lambda r: f"{r.get('de_vs_skip_all_max', float('nan')):.1e}")])
        L.append("")
    if skip_rows:
        t = skip_rows[0]
        L += [f"## Skip rules one at a time at {t['size']} ({t['solver']}, {t['grid']}, {t['dtype']}, the "
              "validation scene at the deepest depth)", ""]
        L += _fmt_table(skip_rows, [("skip", lambda r: r["skip"]), ("time [s]", lambda r: f"{r['seconds']:.3f}"),
                                    ("max ΔE00 vs all off", lambda r: f"{r['de_vs_all_off_max']:.2e}"),
                                    ("columns", lambda r: str(r["columns_solved"])),
                                    ("slabs", lambda r: f"{r['slabs_solved']}/{r['slabs']}"),
                                    ("wavelengths", lambda r: str(r["wavelengths_solved"]))])
        L.append("")
    L += ["## Pareto front (time vs ΔE00 vs MC)", ""]
    cols = [("config", lambda r: r["config"]), (f"{HET_SIZE}² time [ms]", mh), ("4×24² time [ms]", ms),
            ("ΔE00 lesion mean", lambda r: f"{r['de_lesion_mean']:.2f}"), ("max", lambda r: f"{r['de_lesion_max']:.2f}"),
            ("per-pixel p95", lambda r: f"{r['de_pixel_p95_max']:.2f}"),
            ("|grey err|", lambda r: f"{r['grey_abs_err_mean']:.2f}"), ("numerical p95", lambda r: f"{r['de_self']:.3f}"),
            ("dev Rd median", lambda r: f"{r['dev_median']:.3f}"), ("dev Rd p95", lambda r: f"{r['dev_p95']:.3f}")]
    L += _fmt_table(sorted((rows[i] for i in front), key=lambda r: r["seconds_het"]), cols)
    L += ["", "## Pareto front (time vs numerical error)", ""]
    L += _fmt_table(sorted((rows[i] for i in front_self), key=lambda r: r["seconds_het"]), cols)
    L += ["", "All rows: `bench_errors.csv` (per depth: `bench_errors_per_depth.csv`).", ""]
    if timing:
        t = timing[0]
        L += [f"## Scaling (heterogeneous scene, grid {t['grid']}, {t['dtype']}, skip rules on, {device}; one fresh "
              "process per solver and mode, sizes in increasing order, peak = the process's high-water mark)", ""]
        L += _fmt_table(timing, [("solver", lambda r: r["solver"]), ("size", lambda r: r["size"]),
                                 ("mode", lambda r: r["mode"]),
                                 ("time [s]", lambda r: f"{r['seconds']:.3f}" if math.isfinite(r["seconds"])
                                  else r.get("skipped", r.get("error", "failed"))),
                                 ("peak memory [MB]", lambda r: f"{r['peak_mb']:.0f}" if math.isfinite(r["peak_mb"])
                                  else "–")])
        L.append("")
    if compiled:
        c = compiled[0]
        L += [f"## Eager against compiled (torch.compile of the 1-D solver; {c['solver']}, grid {c['grid']}, "
              f"{c['dtype']}, forward, one process)", ""]
        L += _fmt_table(compiled, [("size", lambda r: r["size"]), ("eager [s]", lambda r: f"{r['eager_seconds']:.3f}"),
                                   ("first compiled call [s]", lambda r: f"{r['first_compiled_seconds']:.1f}"),
                                   ("compiled [s]", lambda r: f"{r['compiled_seconds']:.3f}"),
                                   ("eager/compiled", lambda r: f"{r['speedup']:.2f}×"),
                                   ("max |Δ linear|", lambda r: f"{r['max_abs_diff_linear']:.1e}")])
        L += ["", "The first compiled call includes compilation (once per process and layer count); compiled rows "
              "are not in the error table (compiling each 24² configuration would cost more than the whole error "
              "side); the result equals eager to the difference shown.", ""]
    L += ["## Not covered", "",
          "- GPU rows: no GPU was available to this run (`skinoptics bench --device cuda` runs the same benchmark "
          "on one)." if device == "cpu" else f"- Device: {device}.",
          "- The dev-set Rd errors are read from `benchmarks/solvers_accuracy.json`, not re-measured.",
          "- The error side compares 24² images (the size of the MC reference); larger images are timed, not "
          "compared with MC.",
          "- Compiled configurations are timed (eager against compiled above), not in the error table."
          if compile_error is None else f"- The eager-against-compiled run failed: {compile_error}."]
    skipped = [r for r in timing if r.get("skipped")]
    if skipped:
        L.append("- Scaling rows skipped by the per-row budget of the default run: " + "; ".join(
            f"{r['solver']} {r['size']} {r['mode']} ({r['skipped']})" for r in skipped) + ".")
    L += ["",
          "Regenerate: `skinoptics bench --out benchmarks/bench_results` (add `--regenerate-mc` to re-run the "
          "~25 min MC reference)."]
    return "\n".join(L) + "\n", speedup, mc_ref_s


def _configs(quick: bool, solver: str | None = None):
    """Error-side configurations. Phase 1 (``solver=None``): every solver × grid in float64 with the skip rules on.
    Phase 2 (the solver phase 1 recommends): that solver in float32 on every grid, float32 u8 for the other solvers,
    and each skip rule off alone (u8, float64) for every solver."""
    if quick:
        if solver is None:
            return [BenchConfig(s, "u8") for s in SOLVERS] + [BenchConfig("km-calibrated", "p12")]
        return [BenchConfig(solver, "p12", "float32"), BenchConfig(solver, "u8", skip="none")]
    if solver is None:
        return [BenchConfig(s, g) for s in SOLVERS for g in GRIDS] + \
            [BenchConfig(s, g) for s in REFERENCE_SOLVERS for g in REFERENCE_GRIDS]
    errs = [BenchConfig(solver, g, "float32") for g in GRIDS]
    errs += [BenchConfig(s, "u8", "float32") for s in SOLVERS if s != solver]
    errs += [BenchConfig(s, "u8", skip=k) for s in SOLVERS for k in ("none",) + tuple(f"no-{r}" for r in SKIP_RULES)]
    return errs


def run_bench(quick: bool = False, out_dir=DEFAULT_OUT, *, mc_ref=MC_REF, regenerate_mc: bool = False,
              device: str = "cpu", full: bool = False, progress: bool = True) -> dict:
    """Run the benchmark and write CSV/JSON rows, ``pareto.png``, ``scaling.png`` and ``summary.md`` to ``out_dir``.

    Parameters
    ----------
    quick : bool
        Smoke run (< 1 min): 2 depths, 6 configurations, one 64² scaling row per mode, no compilation.
    out_dir : path
        Output folder (created).
    mc_ref : path
        Cached MC reference (``.pt`` written by :func:`run_image_validation`).
    regenerate_mc : bool
        Re-run the MC reference (~25 min) into ``mc_ref`` first.
    device : str
        Torch device of the analytic renders (``"cpu"``, ``"cuda"``); the MC always runs on the CPU.
    full : bool
        Run every scaling row even where its predicted time exceeds the default run's per-row budget
        (:data:`ROW_BUDGET_S`).

    Returns
    -------
    dict
        ``rows``, ``per_depth``, ``skip_rows``, ``timing``, ``compiled``, ``mc``, ``machine``, ``recommended``,
        ``speedup_vs_mc``, ``files``.
    """
    import torch

    torch.set_num_threads(1)
    if device != "cpu" and not (device.startswith("cuda") and torch.cuda.is_available()):
        raise ValidationError("device", device, "'cpu', or 'cuda[:i]' on a machine with a CUDA GPU",
                              source="skinoptics bench")
    mc_ref = Path(mc_ref)
    if regenerate_mc:
        from .validate_images import ImageValidationConfig, run_image_validation

        mc_ref.parent.mkdir(parents=True, exist_ok=True)
        if mc_ref.exists():
            mc_ref.unlink()
        run_image_validation(ImageValidationConfig(depths_mm=REF_DEPTHS_MM, photons=REF_PHOTONS, pixels=24),
                             mc_cache=mc_ref, progress=progress, verbose=False)
    if not mc_ref.is_file():
        raise SkinOpticsError(f"MC reference {mc_ref} is missing; run `skinoptics bench --regenerate-mc`")
    machine = machine_info(1, device)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    dev = _dev_errors(REPO / "benchmarks" / "solvers_accuracy.json")
    t_start = time.perf_counter()
    scene = _Scene(mc_ref, REF_DEPTHS_MM[::3] if quick else REF_DEPTHS_MM, device)
    configs = _configs(quick)
    if progress:
        print(f"error side, phase 1: {len(configs)} configurations × {len(scene.depths)} depths", flush=True)
    rows, per_depth = _error_rows(scene, configs, 1 if quick else 3, dev, machine, progress)
    _, solver = _recommend(rows)
    configs = _configs(quick, solver)
    if progress:
        print(f"error side, phase 2 ({solver}): {len(configs)} configurations", flush=True)
    rows2, per_depth2 = _error_rows(scene, configs, 1 if quick else 3, dev, machine, progress)
    rows, per_depth = rows + rows2, per_depth + per_depth2
    phases = dict(error_side=time.perf_counter() - t_start)
    front = pareto_front(rows, x="seconds_het")
    front_self = pareto_front(rows, x="seconds_het", y="de_self")
    for i, r in enumerate(rows):
        r["pareto"], r["pareto_numerical"] = i in front, i in front_self
    rec, solver = _recommend(rows)
    grid, dtype = rec["grid"], rec["dtype"]
    if progress:
        print(f"recommended: {rec['config']}\nskip rules one at a time:", flush=True)
    skip_rows = _skip_rows_large(scene, solver, grid, dtype, 64 if quick else 256, machine, progress)
    if progress:
        print("scaling:", flush=True)
    if quick:
        plan = [(solver, (64,), False), (solver, (64,), True)]
    else:
        others = [s for s in SOLVERS if s != solver]
        plan = [(solver, (64, 128, 256, 512, 1024), b) for b in (False, True)]
        plan += [(s, (64, 256, 1024), b) for s in others for b in (False, True)]  # budget-guarded
    timing = _timing_rows(plan, SCALING_GRID, SCALING_DTYPE, machine, device, None if full else ROW_BUDGET_S,
                          progress)
    compiled, compile_error = [], None
    if not quick:
        if progress:
            print("eager vs compiled:", flush=True)
        res, err = _run_child("_compile_child", dict(solver=solver, grid=SCALING_GRID, dtype=SCALING_DTYPE,
                                                     sizes=[256],
                                                     repeats=2, device=device), 1800)
        compiled = [dict(solver=solver, grid=SCALING_GRID, dtype=SCALING_DTYPE, **r, **machine) for r in (res or [])]
        if err:
            compile_error = err
            if progress:
                print(f"  compiled run failed: {err}", flush=True)
        for r in compiled:
            if progress:
                _bar_write(f"  {r['size']:<9} eager {r['eager_seconds']:.3f} s  compiled {r['compiled_seconds']:.3f} s"
                           f" (first call {r['first_compiled_seconds']:.1f} s)  max |Δ| {r['max_abs_diff_linear']:.1e}")
    phases["skip_scaling_compiled"] = time.perf_counter() - t_start - phases["error_side"]
    mc = _mc_timing(scene, 2000 if quick else 10_000)
    text, speedup, mc_ref_s = _summary(rows, front, front_self, skip_rows, timing, compiled, mc, machine, quick, rec,
                                       solver, scene.key, device, compile_error)
    mc.update(mc_reference_seconds_extrapolated=mc_ref_s)
    _write_csv(out / "bench_errors.csv", rows)
    _write_csv(out / "bench_errors_per_depth.csv", per_depth)
    _write_csv(out / "bench_skip_rules.csv", skip_rows)
    _write_csv(out / "bench_scaling.csv", timing)
    if compiled:
        _write_csv(out / "bench_compiled.csv", compiled)
    elif (out / "bench_compiled.csv").exists():
        (out / "bench_compiled.csv").unlink()
    result = dict(machine=machine, quick=quick, rows=rows, per_depth=per_depth, skip_rows=skip_rows, timing=timing,
                  compiled=compiled, compile_error=compile_error, mc=mc, recommended=rec["config"],
                  speedup_vs_mc=speedup,
                  bench_seconds=time.perf_counter() - t_start, phase_seconds=phases)
    (out / "bench.json").write_text(json.dumps(result, indent=1, default=str))
    _plots(out, rows, front, front_self, timing, rec)
    (out / "summary.md").write_text(text)
    names = ["bench_errors.csv", "bench_errors_per_depth.csv", "bench_skip_rules.csv", "bench_scaling.csv",
             "bench.json", "pareto.png", "scaling.png", "summary.md"] + (["bench_compiled.csv"] if compiled else [])
    result["files"] = [str(out / f) for f in names]
    if progress:
        print(text)
        print(f"bench took {result['bench_seconds']:.0f} s; wrote {out}")
    return result


def run(args) -> int:
    run_bench(quick=args.quick, out_dir=args.out, regenerate_mc=args.regenerate_mc, device=args.device,
              full=args.full)
    return 0


def add_parser(subparsers):
    import argparse

    p = subparsers.add_parser("bench", help="run time against error of the forward configurations vs Monte Carlo",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="smoke run (< 1 min)")
    p.add_argument("--out", default=str(DEFAULT_OUT), help="output folder (default: benchmarks/bench_results)")
    p.add_argument("--device", default="cpu", help="torch device of the analytic renders: cpu (default) or cuda")
    p.add_argument("--full", action="store_true",
                   help=f"also run the scaling rows predicted to take over {ROW_BUDGET_S:.0f} s each (e.g. 1024² "
                        "forward+backward)")
    p.add_argument("--regenerate-mc", action="store_true",
                   help="re-run the cached MC reference skinoptics/data/mc_images_ref.pt first (~25 min)")
    p.set_defaults(func=run)
    return p
