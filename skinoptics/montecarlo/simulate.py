"""Public entry point of the Monte Carlo reference: :func:`simulate` (inputs, source geometry, tallies, results).

The transport loops are in :mod:`skinoptics.montecarlo.transport`, the result types in
:mod:`skinoptics.montecarlo.result`.

References
----------
- L. Wang, S. L. Jacques & L. Zheng (1995), "MCML — Monte Carlo modeling of light transport in multi-layered
  tissues", Comput. Methods Programs Biomed. 47:131-146.
- L. Wang & S. L. Jacques (1992), *Monte Carlo Modeling of Light Transport in Multi-layered Tissues in Standard
  C* (the MCML manual): radial reflectance Rd(r) per annulus area per photon (§4.2, eq. 4.4).
"""

from __future__ import annotations

import math
import time

import torch

from ..errors import ShapeError, ValidationError
from ..fresnel import normal_incidence, unpolarised
from . import scalar
from . import step_kernel as K
from .inclusion import Cylinder
from .result import ImageGrid, MCResult
from .transport import accumulate, trace_numba, trace_torch

__all__ = ["simulate", "SOURCES", "BACKENDS", "resolve_backend"]

SOURCES = ("pencil", "wide", "diffuse")
BACKENDS = ("auto", "numba", "torch")


def _check_inputs(props, n_photons, source, n_batches):
    if props.mua.dim() != 2:
        raise ShapeError(
            f"simulate: props must have batch shape () i.e. shapes (L, N); got {tuple(props.mua.shape)} "
            "(loop over the batch, or use props.reshape_batch and index)"
        )
    if not isinstance(n_photons, int) or n_photons < 1:
        raise ValidationError("n_photons", n_photons, "an integer ≥ 1", source="simulate")
    if source not in SOURCES:
        raise ValidationError("source", source, f"one of {SOURCES}", source="simulate")
    if not isinstance(n_batches, int) or n_batches < 2:
        raise ValidationError(
            "n_batches", n_batches, "an integer ≥ 2 (sub-runs for the standard error)", source="simulate"
        )
    props.validate("simulate")


def simulate(
    props,
    n_photons: int,
    *,
    seed: int = 0,
    source: str = "pencil",
    inclusion: Cylinder | None = None,
    radial_bins_mm=None,
    image: ImageGrid | tuple | None = None,
    footprint_mm=None,
    n_batches: int = 10,
    batch_size: int = 1 << 16,
    progress: bool = True,
    device=None,
    num_threads: int | None = 1,
    compile: bool = False,
    backend: str = "auto",
    focus_mm=None,
    focus_fraction: float = 0.8,
) -> MCResult:
    """Trace photon packets through a layered stack (optionally with a cylindrical inclusion), MCML-style.

    Parameters
    ----------
    props : OpticalProperties
        The stack, shapes ``(L, N)`` (batch shape must be ``()``): mua, mus [1/mm], g, n, thickness [mm] (the
        last layer may be ``inf``: semi-infinite), n_above / n_below ``(L,)``.
    n_photons : int
        Photons to launch. Each photon is traced at every one of the L wavelengths (independent random walks).
    seed : int
        Seed of the ``torch.Generator``. Same seed, inputs and device → bit-identical tallies.
    source : {"pencil", "wide", "diffuse"}
        ``pencil``: collimated normal incidence at x = y = 0. ``wide``: collimated normal incidence uniform over
        a square/rectangle ``footprint_mm`` (default: the image field of view). ``diffuse``: Lambertian
        (cosine-weighted) incidence from the ambient medium, at x = y = 0 or uniform over ``footprint_mm``.
    inclusion : Cylinder, optional
        A cylindrical lesion with its own optical properties (see :class:`Cylinder`).
    radial_bins_mm : Tensor or float, optional
        Bin edges [mm] of the radial profile Rd(ρ) (ρ measured from the origin), or a bin width [mm] for
        100 bins. Escapes beyond the last edge are not binned (unlike MCML's overflow bin).
    image : ImageGrid or (fov_mm, pixels), optional
        Pixel grid for the reflectance image.
    footprint_mm : float or (float, float), optional
        Size of the uniformly illuminated area (x, y) [mm] for ``wide``/``diffuse`` sources, centred on the
        image centre (or the origin).
    focus_mm : float or (float, float), optional
        Importance sampling of the launch position for an extended source (variance reduction): a fraction
        ``focus_fraction`` of the photons is launched uniformly in a centred rectangle of this size [mm] (e.g. the
        image field of view), the rest uniformly over the whole footprint, and every photon's weight is
        multiplied by (uniform density)/(mixture density), so every tally stays unbiased: inside the focus the
        photons are (1 − q) + q·A_footprint/A_focus times denser with proportionally smaller weights (lower
        noise), outside sparser and heavier. ``specular + Rd + Tt + ΣA`` then equals 1 in expectation (to the
        noise), not per run.
    focus_fraction : float
        q in (0, 1), the share of photons launched in the focus rectangle.
    n_batches : int
        Number of sub-runs for the standard errors (photons are split into equal contiguous sub-runs).
    batch_size : int
        Packets in flight at once (memory vs per-step overhead).
    progress : bool
        Show a tqdm progress bar (only for runs of ≥ 2e5 packets).
    device : torch.device or str, optional
        Where to trace; default ``props.device``.
    num_threads : int or None
        CPU threads for the transport loop (restored afterwards). Default 1: the loop is a long chain of
        small element-wise ops, and intra-op threading gains little on them but collapses when the cores are
        shared with other processes (measured 20× slower). ``None`` keeps torch's current setting.
    compile : bool
        Torch backend only: fuse its per-step kernel with ``torch.compile`` (dynamic shapes), after a one-off
        compilation per process. Reproducible per mode, but not bit-identical between eager and compiled runs.
    backend : {"auto", "numba", "torch"}
        ``numba``: the packet-serial compiled kernel of :mod:`skinoptics.montecarlo.scalar` (CPU only, float64
        arithmetic; ``numba`` is a dependency, and where it cannot be installed ``auto`` falls back to torch;
        compiled once per machine and cached on disk). ``torch``: the vectorised kernel (any device; float32 or float64 as the props). ``auto`` (default):
        numba on CPU when it is installed and ``compile`` is off, else torch. Speeds of each are in
        ``benchmarks/montecarlo_speed.md``. The two backends draw different random numbers: same seed and
        backend → bit-identical tallies; across backends they agree within the standard errors.

    Returns
    -------
    MCResult

    Raises
    ------
    ShapeError
        If the props have a batch shape.
    ValidationError
        On a bad photon count, source, inclusion geometry or optical property.

    References
    ----------
    Wang, Jacques & Zheng (1995), Comput. Methods Programs Biomed. 47:131 (MCML).
    """
    _check_inputs(props, n_photons, source, n_batches)
    backend = resolve_backend(backend, device if device is not None else props.device, compile)
    kw = dict(
        seed=seed,
        source=source,
        inclusion=inclusion,
        radial_bins_mm=radial_bins_mm,
        image=image,
        footprint_mm=footprint_mm,
        n_batches=n_batches,
        batch_size=batch_size,
        progress=progress,
        device=device,
        compile=compile,
        backend=backend,
        focus_mm=focus_mm,
        focus_fraction=focus_fraction,
    )
    if (
        num_threads is not None
        and (device is None or torch.device(device).type == "cpu")
        and props.device.type == "cpu"
    ):
        old_threads = torch.get_num_threads()
        torch.set_num_threads(int(num_threads))
        try:
            return _simulate(props, n_photons, **kw)
        finally:
            torch.set_num_threads(old_threads)
    return _simulate(props, n_photons, **kw)


def resolve_backend(backend: str, device, compile: bool = False) -> str:
    """The transport kernel :func:`simulate` uses: ``"numba"`` or ``"torch"`` (see its ``backend`` argument).

    Raises
    ------
    ValidationError
        On an unknown backend, numba on a non-CPU device, numba with ``compile=True``, or numba not installed.
    """
    if backend not in BACKENDS:
        raise ValidationError("backend", backend, f"one of {BACKENDS}", source="simulate")
    cpu = torch.device(device).type == "cpu"
    if backend == "auto":
        return "numba" if (scalar.HAVE_NUMBA and cpu and not compile) else "torch"
    if backend == "numba":
        if not scalar.HAVE_NUMBA:
            raise ValidationError(
                "backend",
                backend,
                "'torch' or 'auto' (numba, a dependency of skinoptics, is not installed here: pip install numba)",
                source="simulate",
            )
        if not cpu or compile:
            raise ValidationError("backend", backend, "'torch' for a non-CPU device or compile=True", source="simulate")
    return backend


def _simulate(
    props,
    n_photons,
    *,
    seed,
    source,
    inclusion,
    radial_bins_mm,
    image,
    footprint_mm,
    n_batches,
    batch_size,
    progress,
    device,
    compile=False,
    backend="torch",
    focus_mm=None,
    focus_fraction=0.8,
) -> MCResult:
    if n_batches > n_photons:
        n_batches = max(2, min(n_batches, n_photons))
    dev = torch.device(device) if device is not None else props.device
    p = props.to(dev)
    dt = p.dtype
    L, N = p.mua.shape
    if isinstance(image, tuple):
        image = ImageGrid(*image)
    total_thickness = float(p.thickness[0].sum())
    incl_optics = incl_geom = None
    cyl = None
    if inclusion is not None:
        if not isinstance(inclusion, Cylinder):
            raise ValidationError(
                "inclusion", type(inclusion).__name__, "a skinoptics.montecarlo.Cylinder", source="simulate"
            )
        inclusion.validate_geometry(total_thickness)
        incl_optics = inclusion.optics(L, p.mua)
        zt, zb = float(inclusion.top_mm), float(inclusion.top_mm + inclusion.thickness_mm)
        incl_geom = (zt, zb)
        cyl = (float(inclusion.x0_mm), float(inclusion.y0_mm), float(inclusion.radius_mm), zt, zb)
    tab = K.Tables(p.mua, p.mus, p.g, p.n, p.thickness, p.n_above, p.n_below, incl_optics, incl_geom)
    M, MX, INCL, ABOVE, BELOW = tab.M, tab.MX, N, tab.ABOVE, tab.BELOW

    # ---------------------------------------------------------------- source geometry
    center = image.center_mm if image is not None else (0.0, 0.0)
    if footprint_mm is None and image is not None:
        footprint_mm = image.fov_xy
    if source == "wide" and footprint_mm is None:
        raise ValidationError(
            "footprint_mm", None, "a size [mm] (or an image grid) for the wide-field source", source="simulate"
        )
    extended = source in ("wide", "diffuse") and footprint_mm is not None
    if extended:
        fp = (
            (float(footprint_mm), float(footprint_mm))
            if not isinstance(footprint_mm, (tuple, list))
            else (float(footprint_mm[0]), float(footprint_mm[1]))
        )
        if not (fp[0] > 0 and fp[1] > 0):
            raise ValidationError("footprint_mm", footprint_mm, "(0, inf) mm", source="simulate")
    focus = None
    if focus_mm is not None:
        if not extended:
            raise ValidationError(
                "focus_mm", focus_mm, "None unless the source is extended (a footprint)", source="simulate"
            )
        focus = (
            (float(focus_mm), float(focus_mm))
            if not isinstance(focus_mm, (tuple, list))
            else (float(focus_mm[0]), float(focus_mm[1]))
        )
        if not (0 < focus[0] <= fp[0] and 0 < focus[1] <= fp[1]):
            raise ValidationError("focus_mm", focus_mm, f"(0, footprint {fp}] mm", source="simulate")
        if not (0.0 < float(focus_fraction) < 1.0):
            raise ValidationError("focus_fraction", focus_fraction, "(0, 1)", source="simulate")
        q = float(focus_fraction)
        a_fp, a_fo = fp[0] * fp[1], focus[0] * focus[1]
        focus_weight = (1.0 / ((1.0 - q) + q * a_fp / a_fo), 1.0 / (1.0 - q))  # inside, outside the focus

    # ---------------------------------------------------------------- tallies (float64, flat)
    td = torch.float64 if dev.type in ("cpu", "cuda") else dt
    KL = n_batches * L
    t_R = torch.zeros(KL, dtype=td, device=dev)
    t_T = torch.zeros(KL, dtype=td, device=dev)
    t_S = torch.zeros(KL, dtype=td, device=dev)
    t_G = torch.zeros(KL, dtype=td, device=dev)
    t_X = torch.zeros(KL, dtype=td, device=dev)
    t_A = torch.zeros(KL * M, dtype=td, device=dev)
    edges = None
    if radial_bins_mm is not None:
        edges = torch.as_tensor(radial_bins_mm, dtype=dt, device=dev)
        if edges.dim() == 0:
            edges = torch.arange(101, dtype=dt, device=dev) * edges
        if edges.dim() != 1 or edges.numel() < 2 or not bool((edges[1:] > edges[:-1]).all()) or float(edges[0]) < 0:
            raise ValidationError(
                "radial_bins_mm", "non-increasing or negative edges", "increasing edges ≥ 0 mm", source="simulate"
            )
        n_bins = edges.numel() - 1
        t_rad = torch.zeros(KL * n_bins, dtype=td, device=dev)
    if image is not None:
        (fx, fy), (nx, ny) = image.fov_xy, image.pixels_xy
        if not (fx > 0 and fy > 0 and nx >= 1 and ny >= 1):
            raise ValidationError("image", image, "fov > 0 mm and ≥ 1 pixel", source="simulate")
        x_lo, y_lo = center[0] - fx / 2, center[1] - fy / 2
        t_img = torch.zeros(KL * nx * ny, dtype=td, device=dev)

    gen = torch.Generator(device=dev)
    gen.manual_seed(int(seed))

    def rand(n):
        return torch.rand(n, generator=gen, device=dev, dtype=dt)

    n_above_w = p.n_above.reshape(-1)
    total_packets = n_photons * L
    per_batch = torch.tensor(
        [(n_photons * (k + 1)) // n_batches - (n_photons * k) // n_batches for k in range(n_batches)],
        dtype=td,
        device=dev,
    )

    # ---------------------------------------------------------------- launch
    def launch(start, count):
        k = torch.arange(start, start + count, device=dev)
        photon = torch.div(k, L, rounding_mode="floor")
        wl = k - photon * L
        bid = torch.div(photon * n_batches, n_photons, rounding_mode="floor")
        zeros = torch.zeros(count, dtype=dt, device=dev)
        ws = None
        if extended:
            x = center[0] + (rand(count) - 0.5) * fp[0]
            y = center[1] + (rand(count) - 0.5) * fp[1]
            if focus is not None:  # mixture: q in the focus rectangle, 1 − q over the footprint
                pick = rand(count) < q
                x = torch.where(pick, center[0] + (rand(count) - 0.5) * focus[0], x)
                y = torch.where(pick, center[1] + (rand(count) - 0.5) * focus[1], y)
                in_f = ((x - center[0]).abs() <= focus[0] / 2) & ((y - center[1]).abs() <= focus[1] / 2)
                ws = torch.where(in_f, focus_weight[0], focus_weight[1]).to(dt)
        else:
            x, y = zeros.clone(), zeros.clone()
        z = zeros.clone()
        med = tab.first_layer[wl].clone()
        if cyl is not None and cyl[3] == 0.0:
            inside = (x - cyl[0]) ** 2 + (y - cyl[1]) ** 2 <= cyl[2] ** 2
            med = torch.where(inside, torch.full_like(med, INCL), med)
        n1 = n_above_w[wl]
        n2 = tab.n_ext[wl * MX + med]
        if source == "diffuse":
            cos_i = torch.sqrt(rand(count))  # Lambertian: cos θ = sqrt(ξ)
            phi = 2.0 * math.pi * rand(count)
            r_sp = unpolarised(cos_i, n1, n2)
            eta = n1 / n2
            sin_i = torch.sqrt((1.0 - cos_i * cos_i).clamp_min(0.0))
            sin_t = (eta * sin_i).clamp(max=1.0)
            ux, uy = sin_t * torch.cos(phi), sin_t * torch.sin(phi)
            uz = torch.sqrt((1.0 - sin_t * sin_t).clamp_min(0.0))
        else:
            r_sp = normal_incidence(n1, n2)
            ux, uy, uz = zeros.clone(), zeros.clone(), torch.ones_like(zeros)
        w = 1.0 - r_sp
        if ws is not None:
            r_sp, w = r_sp * ws, w * ws
        accumulate(t_S, bid * L + wl, r_sp)
        s = zeros.clone()
        return [x, y, z, ux, uy, uz, w, s, med, wl, bid]

    bar = None
    if progress and total_packets >= 200_000:
        from tqdm.auto import tqdm

        bar = tqdm(total=n_photons, unit="photon", desc="MC", leave=False)
    if backend == "numba":
        tallies = (
            t_R,
            t_T,
            t_G,
            t_X,
            t_A,
            edges,
            t_rad if edges is not None else None,
            (x_lo, y_lo, nx, ny, fx / nx, fy / ny) if image is not None else None,
            t_img if image is not None else None,
        )
        t0 = time.perf_counter()
        packet_steps, jit_s = trace_numba(
            tab, (L, M, MX, INCL, ABOVE, BELOW), cyl, seed, launch, total_packets, batch_size, tallies, bar, L
        )
        elapsed = time.perf_counter() - t0 - jit_s
        it = 0
        if bar is not None:
            bar.close()
    else:
        jit_s = 0.0
        elapsed, it, packet_steps = trace_torch(
            (tab, M, MX, INCL, ABOVE, BELOW, cyl),
            compile,
            launch,
            total_packets,
            batch_size,
            rand,
            L,
            bar,
            (t_A, t_G, t_T, t_X, t_R),
            (t_rad, edges) if edges is not None else None,
            (t_img, x_lo, y_lo, nx, ny, fx / nx, fy / ny) if image is not None else None,
        )
        if bar is not None:
            bar.close()

    # ---------------------------------------------------------------- results
    def mean_se(t, extra_shape=()):
        per = t.reshape(n_batches, L, *extra_shape)
        nk = per_batch.reshape(n_batches, *([1] * (1 + len(extra_shape))))
        est = per / nk
        mean = per.sum(0) / n_photons
        se = est.std(0, unbiased=True) / math.sqrt(n_batches)
        return mean.to(dt), se.to(dt)

    rd, rd_se = mean_se(t_R)
    tt, tt_se = mean_se(t_T)
    spec = (t_S.reshape(n_batches, L).sum(0) / n_photons).to(dt)
    gain = (t_G.reshape(n_batches, L).sum(0) / n_photons).to(dt)
    lostw = (t_X.reshape(n_batches, L).sum(0) / n_photons).to(dt)
    absorbed = (t_A.reshape(n_batches, L, M).sum(0) / n_photons).to(dt)
    rad = rad_se = img = img_se = None
    if edges is not None:
        rad, rad_se = mean_se(t_rad, (n_bins,))
        area = math.pi * (edges[1:] ** 2 - edges[:-1] ** 2)
        rad, rad_se = rad / area, rad_se / area
    if image is not None:
        img, img_se = mean_se(t_img, (ny, nx))
        scale = (fp[0] * fp[1] if extended else 1.0) / image.pixel_area_mm2
        img, img_se = img * scale, img_se * scale
    return MCResult(
        diffuse_reflectance=rd,
        diffuse_reflectance_se=rd_se,
        transmittance=tt,
        transmittance_se=tt_se,
        specular=spec,
        absorbed=absorbed[:, :N],
        absorbed_inclusion=absorbed[:, N] if cyl is not None else None,
        roulette_gain=gain,
        lost=lostw,
        radial_edges_mm=edges,
        radial_reflectance=rad,
        radial_reflectance_se=rad_se,
        image=img,
        image_se=img_se,
        n_photons=n_photons,
        elapsed_s=elapsed,
        wavelengths=p.wavelengths,
        source=source,
        n_batches=n_batches,
        extra={
            "iterations": it,
            "batch_size": batch_size,
            "packet_steps": packet_steps,
            "backend": backend,
            "jit_s": jit_s,
        },
    )
