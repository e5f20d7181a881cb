"""The photon transport loops behind :func:`skinoptics.montecarlo.simulate`: the vectorised torch kernel (every packet
in flight advances one MCML step per iteration) and the driver of the packet-serial numba kernel of
:mod:`skinoptics.montecarlo.scalar`, with the deterministic tally update both use.

Lengths in mm, mua and mus in 1/mm; packets are (photon, wavelength) pairs; tallies are flat float64 tensors indexed
``(sub-run · L + wavelength)`` (times the medium, radial bin or pixel where they have one).

References
----------
- L. Wang, S. L. Jacques & L. Zheng (1995), "MCML — Monte Carlo modeling of light transport in multi-layered
  tissues", Comput. Methods Programs Biomed. 47:131-146.
"""

from __future__ import annotations

import math
import time

import torch
from torch import Tensor

from . import scalar
from . import step_kernel as K

__all__ = ["accumulate", "segment_add", "trace_torch", "trace_numba", "compiled_step"]


def accumulate(target: Tensor, index: Tensor, values: Tensor) -> None:
    """target[index] += values, deterministic on every device (CPU: ``index_add_``; elsewhere: sorted segment sums)."""
    if index.numel() == 0:
        return
    values = values.to(target.dtype)
    if target.device.type == "cpu":
        target.index_add_(0, index, values)
        return
    segment_add(target, index, values)


def segment_add(target: Tensor, index: Tensor, values: Tensor) -> None:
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


def trace_torch(geo, compile, launch, total_packets, batch_size, rand, L, bar, tallies, radial, img):
    """Vectorised torch transport: every packet in flight advances one step per iteration; dead packets are
    compacted away and new ones launched. Returns (elapsed [s], iterations, packet-steps)."""
    t_A, t_G, t_T, t_X, t_R = tallies
    state = launch(0, min(batch_size, total_packets))
    launched = state[0].numel()
    done_reported = 0
    t0 = time.perf_counter()
    it = 0
    packet_steps = 0
    step_fn = compiled_step() if compile else _step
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
        accumulate(t_A, dA_idx, dA)
        accumulate(t_G, bl, gain)
        accumulate(t_T, bl, wT)
        accumulate(t_X, bl, wX)
        accumulate(t_R, bl, wR)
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
                accumulate(t_rad, eb[ok] * n_bins + ib[ok], ew[ok])
            if img is not None:
                t_img, x_lo, y_lo, nx, ny, pdx, pdy = img
                ix = torch.floor((ex_ - x_lo) / pdx).long()
                iy = torch.floor((ey_ - y_lo) / pdy).long()
                ok = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
                accumulate(t_img, (eb[ok] * ny + iy[ok]) * nx + ix[ok], ew[ok])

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


def trace_numba(tab, geo_ints, cyl, seed, launch, total_packets, batch_size, tallies, bar, L):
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


def compiled_step():
    """The per-step kernel fused by ``torch.compile`` (dynamic shapes), compiled once per process."""
    global _COMPILED
    if _COMPILED is None:
        _COMPILED = torch.compile(_step, dynamic=True)
    return _COMPILED
