"""Public entry point of the Monte Carlo reference: :func:`simulate` and its :class:`MCResult`.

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
from dataclasses import dataclass, field

import torch
from torch import Tensor

from ..errors import ShapeError, ValidationError
from ..fresnel import normal_incidence, unpolarised
from . import _kernel as K
from . import scalar
from .inclusion import Cylinder

__all__ = ["simulate", "MCResult", "ImageGrid", "SOURCES", "BACKENDS", "resolve_backend"]

SOURCES = ("pencil", "wide", "diffuse")
BACKENDS = ("auto", "numba", "torch")


@dataclass(frozen=True)
class ImageGrid:
    """A pixel grid on the tissue surface for the reflectance image.

    Attributes
    ----------
    fov_mm : float or (float, float)
        Field of view (x, y) [mm], centred on ``center_mm``.
    pixels : int or (int, int)
        Number of pixels (nx, ny).
    center_mm : (float, float)
        Centre of the field of view [mm].
    """

    fov_mm: float | tuple[float, float]
    pixels: int | tuple[int, int]
    center_mm: tuple[float, float] = (0.0, 0.0)

    @property
    def fov_xy(self) -> tuple[float, float]:
        f = self.fov_mm
        return (float(f), float(f)) if not isinstance(f, (tuple, list)) else (float(f[0]), float(f[1]))

    @property
    def pixels_xy(self) -> tuple[int, int]:
        p = self.pixels
        return (int(p), int(p)) if not isinstance(p, (tuple, list)) else (int(p[0]), int(p[1]))

    @property
    def pixel_area_mm2(self) -> float:
        (fx, fy), (nx, ny) = self.fov_xy, self.pixels_xy
        return (fx / nx) * (fy / ny)


@dataclass
class MCResult:
    """Tallies of a Monte Carlo run, per wavelength. All reflectances exclude the specular part unless named so.

    Attributes
    ----------
    diffuse_reflectance, diffuse_reflectance_se : Tensor (L,)
        Diffuse reflectance Rd (weight escaping through the top surface per photon) and its standard error
        (standard deviation of the sub-run means / sqrt(number of sub-runs)) [dimensionless].
    transmittance, transmittance_se : Tensor (L,)
        Total transmittance through the bottom of the stack and its standard error [dimensionless].
    specular : Tensor (L,)
        Specular reflectance at entry [dimensionless].
    absorbed : Tensor (L, N)
        Fraction absorbed per layer (zero-thickness layers absorb nothing) [dimensionless].
    absorbed_inclusion : Tensor (L,) or None
        Fraction absorbed in the inclusion.
    roulette_gain : Tensor (L,)
        Net weight per photon created by Russian roulette (zero on average). ``specular + Rd + Tt + ΣA −
        roulette_gain − lost == 1`` to float rounding.
    lost : Tensor (L,)
        Weight per photon that left to infinity sideways (only possible in non-scattering media) [dimensionless].
    radial_edges_mm : Tensor (B+1,) or None
        Bin edges of the radial profile [mm].
    radial_reflectance, radial_reflectance_se : Tensor (L, B) or None
        Rd(ρ): weight escaping in each annulus per annulus area per photon [1/mm²] (MCML convention).
    image, image_se : Tensor (L, ny, nx) or None
        Reflectance image. For an extended source (``wide``, or ``diffuse`` with a footprint) it is the local
        diffuse reflectance under the incident fluence [dimensionless]; for a point source it is weight per pixel
        area per photon [1/mm²].
    n_photons : int
        Photons traced (each at every wavelength).
    elapsed_s : float
        Wall-clock time of the transport [s].
    photons_per_second : float
        ``n_photons / elapsed_s`` (photons traced at all L wavelengths each).
    packets_per_second : float
        ``n_photons · L / elapsed_s`` (photon-wavelength packets).
    """

    diffuse_reflectance: Tensor
    diffuse_reflectance_se: Tensor
    transmittance: Tensor
    transmittance_se: Tensor
    specular: Tensor
    absorbed: Tensor
    absorbed_inclusion: Tensor | None
    roulette_gain: Tensor
    lost: Tensor
    radial_edges_mm: Tensor | None
    radial_reflectance: Tensor | None
    radial_reflectance_se: Tensor | None
    image: Tensor | None
    image_se: Tensor | None
    n_photons: int
    elapsed_s: float
    wavelengths: Tensor | None = None
    source: str = "pencil"
    n_batches: int = 1
    extra: dict = field(default_factory=dict)

    @property
    def photons_per_second(self) -> float:
        return self.n_photons / max(self.elapsed_s, 1e-12)

    @property
    def packets_per_second(self) -> float:
        return self.n_photons * self.diffuse_reflectance.shape[-1] / max(self.elapsed_s, 1e-12)

    @property
    def total_reflectance(self) -> Tensor:
        """Rd + specular [dimensionless]."""
        return self.diffuse_reflectance + self.specular

    @property
    def energy_balance(self) -> Tensor:
        """specular + Rd + Tt + absorbed − roulette gain − lost: equals 1 to float rounding (L,)."""
        a = self.absorbed.sum(-1)
        if self.absorbed_inclusion is not None:
            a = a + self.absorbed_inclusion
        return self.specular + self.diffuse_reflectance + self.transmittance + a - self.roulette_gain - self.lost


# ----------------------------------------------------------------------------------------------------------------
def _accumulate(target: Tensor, index: Tensor, values: Tensor) -> None:
    """target[index] += values, deterministic on every device (CPU: index_add_; elsewhere: sorted segment sums)."""
    if index.numel() == 0:
        return
    values = values.to(target.dtype)
    if target.device.type == "cpu":
        target.index_add_(0, index, values)
        return
    _segment_add(target, index, values)


def _segment_add(target: Tensor, index: Tensor, values: Tensor) -> None:
    """Deterministic scatter-add: CUDA atomics are not bit-reproducible, so sort (stable), take segment sums from a
    float64 cumulative sum, and add them with unique indices (a plain indexed add)."""
    order = torch.argsort(index, stable=True)
    idx_s = index[order]
    val_s = values[order].to(torch.float64)
    uniq, counts = torch.unique_consecutive(idx_s, return_counts=True)
    ends = torch.cumsum(counts, 0) - 1
    cs = torch.cumsum(val_s, 0)
    seg = cs[ends]
    seg = torch.cat([seg[:1], seg[1:] - seg[:-1]])
    target[uniq] += seg.to(target.dtype)


def _step(state, u, geo):
    """One MCML hop-drop-spin / cross-or-not iteration for every packet (full-array, branch-free).

    ``u`` holds 5 uniform random numbers per packet: free path, HG cosine, azimuth, Fresnel, roulette.
    Returns the new state and the deposits: (tally index, absorbed index, absorbed weight, escaped up,
    escaped down, lost, roulette gain), each per packet (zeros where nothing happened).
    """
    tab, M, MX, INCL, ABOVE, BELOW, cyl = geo
    x, y, z, ux, uy, uz, w, s, med, wl, bid = state
    L = tab.L
    zero = torch.zeros_like(w)
    idx = wl * M + med
    mut = tab.mut[idx]
    ztop, zbot = tab.ztop[idx], tab.zbot[idx]
    s = torch.where(s <= 0, -torch.log1p(-u[0]), s)  # MCML eq. 3.5: s = −ln ξ
    step = s / mut  # [mm]; inf where mut = 0
    d_b = K.distance_to_planes(z, uz, ztop, zbot)
    kind = None
    if cyl is not None:
        inside = med == INCL
        d_c, is_side = K.inclusion_distances(x, y, z, ux, uy, uz, inside, cyl)
        use_c = torch.where(inside, d_c < d_b, d_c <= d_b)  # entering wins ties with layer planes
        d_b = torch.where(use_c, d_c, d_b)
        # kind: 0 plane (or a flat face from inside), 1 enter via face, 2 enter via side, 3 exit via side
        kind = torch.where(use_c, torch.where(inside, 3, torch.where(is_side, 2, 1)), 0)
    hit = step > d_b  # MCML HitBoundary: s > dl_b
    travel = torch.where(hit, d_b, step)
    lost = ~torch.isfinite(travel) & (w > 0)
    travel = torch.where(lost, zero, travel)
    x = x + ux * travel
    y = y + uy * travel
    z = z + uz * travel
    plane_hit = hit if kind is None else hit & (kind == 0)
    z = torch.where(plane_hit, torch.where(uz > 0, zbot, ztop), z)  # exactly on the plane
    # the unused dimensionless step is carried over (MCML eq. 3.18); unchanged in a medium with mut = 0
    s = torch.where(hit, torch.where(mut > 0, (step - d_b) * mut, s), zero)

    # -------- drop (implicit capture, MCML eq. 3.22) and spin (eq. 3.28-3.31)
    inter = ~hit & ~lost
    dA = torch.where(inter, w * tab.absorb_frac[idx], zero)
    w = w - dA
    cos_t = K.hg_cosine(tab.g[idx], u[1])
    sux, suy, suz = K.spin(ux, uy, uz, cos_t, 2.0 * math.pi * u[2])

    # -------- boundary: Fresnel reflect or refract (MCML CrossOrNot)
    sgn = torch.where(uz > 0, 1.0, -1.0).to(uz.dtype)
    nb = torch.where(uz < 0, tab.up[idx], tab.dn[idx])
    mx, my, mz = zero, zero, sgn
    if kind is not None:
        nb = torch.where((kind == 1) | (kind == 2), INCL, nb)
        side = (kind == 2) | (kind == 3)
        rx, ry = x - cyl[0], y - cyl[1]
        rn = torch.sqrt(rx * rx + ry * ry)
        rn = torch.where(rn > 0, rn, 1.0)
        rx, ry = rx / rn, ry / rn
        sg = torch.where(ux * rx + uy * ry >= 0, 1.0, -1.0).to(uz.dtype)
        mx = torch.where(side, sg * rx, mx)
        my = torch.where(side, sg * ry, my)
        mz = torch.where(side, zero, mz)
        nb = torch.where(kind == 3, tab.layer_at(wl, z), nb)
    n1 = tab.n_ext[wl * MX + med]
    n2 = tab.n_ext[wl * MX + nb]
    bux, buy, buz, trans = K.refract(ux, uy, uz, mx, my, mz, n1, n2, u[3])
    if kind is not None:  # keep unit length after refraction about a tilted normal
        norm = torch.sqrt(bux * bux + buy * buy + buz * buz)
        bux, buy, buz = bux / norm, buy / norm, buz / norm
    bh = hit & ~lost
    ux = torch.where(bh, bux, torch.where(inter, sux, ux))
    uy = torch.where(bh, buy, torch.where(inter, suy, uy))
    uz = torch.where(bh, buz, torch.where(inter, suz, uz))
    trans = bh & trans
    med = torch.where(trans, nb, med)
    up_esc = trans & (nb == ABOVE)
    dn_esc = trans & (nb == BELOW)
    wR = torch.where(up_esc, w, zero)
    wT = torch.where(dn_esc, w, zero)
    esc = up_esc | dn_esc
    w = torch.where(esc, zero, w)
    med = torch.where(esc, 0, med)

    # -------- packets that run off to infinity (only possible in a medium with mut = 0)
    to_t = lost & (uz > 0) & (tab.dn[idx] == BELOW)
    wT = wT + torch.where(to_t, w, zero)
    wX = torch.where(lost & ~to_t, w, zero)
    w = torch.where(lost, zero, w)

    # -------- Russian roulette (MCML §3.8): below WEIGHT, survive with CHANCE and weight/CHANCE
    low = (w > 0) & (w < K.WEIGHT_THRESHOLD)
    nw = torch.where(low, torch.where(u[4] <= K.ROULETTE_CHANCE, w / K.ROULETTE_CHANCE, zero), w)
    gain = nw - w
    w = nw
    bl = bid * L + wl
    dA_idx = bl * M + idx - wl * M  # (bid*L + wl)*M + med of the medium where the drop happened
    return [x, y, z, ux, uy, uz, w, s, med, wl, bid], (bl, dA_idx, dA, wR, wT, wX, gain)


def _trace_torch(geo, compile, launch, total_packets, batch_size, rand, L, bar, tallies, radial, img):
    """Vectorised torch transport: every packet in flight advances one step per iteration; dead packets are
    compacted away and new ones launched. Returns (elapsed [s], iterations, packet-steps)."""
    t_A, t_G, t_T, t_X, t_R = tallies
    state = launch(0, min(batch_size, total_packets))
    launched = state[0].numel()
    done_reported = 0
    t0 = time.perf_counter()
    it = 0
    packet_steps = 0
    step_fn = _compiled_step() if compile else _step
    while True:
        P = state[0].numel()
        if P == 0:
            break
        it += 1
        packet_steps += P
        u = rand(5 * P).reshape(5, P)
        state, dep = step_fn(state, u, geo)
        x, y, z, ux, uy, uz, w, s, med, wl, bid = state
        bl, dA_idx, dA, wR, wT, wX, gain = dep
        _accumulate(t_A, dA_idx, dA)
        _accumulate(t_G, bl, gain)
        _accumulate(t_T, bl, wT)
        _accumulate(t_X, bl, wX)
        _accumulate(t_R, bl, wR)
        if radial is not None or img is not None:
            # an escaping packet leaves at its current (x, y): bin the escapes by radius and by pixel
            ei = torch.nonzero(wR > 0).squeeze(1)
            ex_, ey_, ew, eb = x[ei], y[ei], wR[ei], bl[ei]
            if radial is not None:
                t_rad, edges = radial
                n_bins = edges.numel() - 1
                rho = torch.sqrt(ex_ * ex_ + ey_ * ey_)
                ib = torch.bucketize(rho, edges, right=True) - 1
                ok = (ib >= 0) & (ib < n_bins)
                _accumulate(t_rad, eb[ok] * n_bins + ib[ok], ew[ok])
            if img is not None:
                t_img, x_lo, y_lo, nx, ny, pdx, pdy = img
                ix = torch.floor((ex_ - x_lo) / pdx).long()
                iy = torch.floor((ey_ - y_lo) / pdy).long()
                ok = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
                _accumulate(t_img, (eb[ok] * ny + iy[ok]) * nx + ix[ok], ew[ok])

        # -------- compaction and refill
        alive = w > 0
        n_alive = int(alive.sum())
        need_refill = launched < total_packets and n_alive < 0.8 * batch_size
        if need_refill or n_alive < 0.75 * P:
            keep = torch.nonzero(alive).squeeze(1)
            state = [t[keep] for t in state]
            if bar is not None:
                done_photons = (launched - n_alive) // L
                bar.update(done_photons - done_reported)
                done_reported = done_photons
            if need_refill:
                count = min(batch_size - n_alive, total_packets - launched)
                new = launch(launched, count)
                launched += count
                state = [torch.cat([a, b]) for a, b in zip(state, new)]
    return time.perf_counter() - t0, it, packet_steps


def _np(t: Tensor, dtype):
    """A contiguous CPU numpy array of t (a view where the dtype already matches)."""
    return t.detach().to("cpu", dtype).contiguous().numpy()


def _trace_numba(tab, geo_ints, cyl, seed, launch, total_packets, batch_size, tallies, bar, L):
    """Packet-serial numba transport (:func:`skinoptics.montecarlo.scalar.trace_packets`), launched in chunks of
    ``batch_size`` packets. The float64 CPU tallies are updated in place. Returns (packet-steps, JIT [s]): the
    time spent compiling or loading the cached kernel, measured on an empty call, so it can be excluded from
    the transport rate."""
    import numpy as np

    f64, i64 = torch.float64, torch.int64
    t_R, t_T, t_G, t_X, t_A, edges, t_rad, img_geom, t_img = tallies
    empty = np.zeros(0, dtype=np.float64)
    tabs = (
        _np(tab.mut, f64),
        _np(tab.absorb_frac, f64),
        _np(tab.g, f64),
        _np(tab.ztop, f64),
        _np(tab.zbot, f64),
        _np(tab.n_ext, f64),
        _np(tab.up, i64),
        _np(tab.dn, i64),
        _np(tab.first_layer, i64),
        _np(tab.last_layer, i64),
        _np(tab.zbot_layers, f64),
    )
    cyl_a = np.array(cyl if cyl is not None else (0.0, 0.0, 0.0, 0.0, 0.0), dtype=np.float64)
    outs = (
        t_R.numpy(),
        t_T.numpy(),
        t_G.numpy(),
        t_X.numpy(),
        t_A.numpy(),
        _np(edges, f64) if edges is not None else empty,
        t_rad.numpy() if t_rad is not None else empty,
        np.array(img_geom if img_geom is not None else (0.0, 0.0, 0.0, 0.0, 1.0, 1.0), dtype=np.float64),
        t_img.numpy() if t_img is not None else empty,
    )
    t0 = time.perf_counter()
    ef, ei = np.zeros(0, dtype=np.float64), np.zeros(0, dtype=np.int64)
    scalar.trace_packets(ef, ef, ef, ef, ef, ef, ef, ei, ei, ei, 0, 0, *tabs, *geo_ints, cyl_a, *outs)
    jit_s = time.perf_counter() - t0
    steps = 0
    launched = 0
    while launched < total_packets:
        count = min(batch_size, total_packets - launched)
        x, y, z, ux, uy, uz, w, _s, med, wl, bid = launch(launched, count)
        steps += scalar.trace_packets(
            _np(x, f64),
            _np(y, f64),
            _np(z, f64),
            _np(ux, f64),
            _np(uy, f64),
            _np(uz, f64),
            _np(w, f64),
            _np(med, i64),
            _np(wl, i64),
            _np(bid, i64),
            launched,
            int(seed),
            *tabs,
            *geo_ints,
            cyl_a,
            *outs,
        )
        launched += count
        if bar is not None:
            bar.update((launched // L) - ((launched - count) // L))
    return steps, jit_s


_COMPILED = None


def _compiled_step():
    global _COMPILED
    if _COMPILED is None:
        _COMPILED = torch.compile(_step, dynamic=True)
    return _COMPILED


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
        _accumulate(t_S, bid * L + wl, r_sp)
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
        packet_steps, jit_s = _trace_numba(
            tab, (L, M, MX, INCL, ABOVE, BELOW), cyl, seed, launch, total_packets, batch_size, tallies, bar, L
        )
        elapsed = time.perf_counter() - t0 - jit_s
        it = 0
        if bar is not None:
            bar.close()
    else:
        jit_s = 0.0
        elapsed, it, packet_steps = _trace_torch(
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
