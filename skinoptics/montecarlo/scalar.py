"""Packet-serial Monte Carlo transport compiled with numba — the default CPU path of :func:`simulate`.

Same physics and the same conventions as the vectorised torch kernel in ``step_kernel.py`` / ``transport.py``
(MCML, Wang, Jacques & Zheng 1995, Comput. Methods Programs Biomed. 47:131-146; section numbers refer to the
MCML manual, Wang & Jacques 1992):

- dimensionless free path s = −ln ξ (§3.2, eq. 3.5), carried across boundaries (§3.4, eq. 3.18-3.19);
- implicit capture ΔW = W·μa/μt (§3.6, eq. 3.22);
- Henyey-Greenstein deflection (eq. 3.28) and MCML's direction update (eq. 3.30-3.31), the azimuth drawn by
  rejection in the unit disc instead of cos/sin of 2πξ (the same uniform distribution, no trigonometry);
- Fresnel reflect-or-refract with total internal reflection, all-or-none splitting (§3.5, eq. 3.36), at the
  layer planes and at the faces and side of the cylindrical inclusion;
- Russian roulette below W = 1e-4 with survival chance 0.1 (§3.8).

Why a second kernel: the torch kernel advances every packet one step per ~150 tensor operations, which is
memory-bound and launch-bound on a CPU (about 0.1-0.4× MCML per core). Tracing one packet at a time to its
death in compiled scalar code, as MCML does, keeps the state in registers and draws only the random numbers a
step needs. The torch kernel stays for GPUs and as the independent check of this one (tests compare them).

Random numbers: every packet has its own SplitMix64 stream (Steele, Lea & Flood 2014, "Fast splittable
pseudorandom number generators", OOPSLA), seeded from (seed, global packet index), so tallies do not depend on
batching. The arithmetic is float64 throughout (a scalar loop gains nothing from float32).

Numba (https://numba.pydata.org) is an optional dependency (extra ``mc``); without it :func:`simulate` falls
back to the torch kernel.
"""

from __future__ import annotations

import math

import numpy as np

try:  # optional dependency
    import numba

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised only without numba
    numba = None
    HAVE_NUMBA = False

from .step_kernel import ROULETTE_CHANCE, WEIGHT_THRESHOLD  # MCML "CHANCE" and "WEIGHT": one home for both kernels

__all__ = ["HAVE_NUMBA", "trace_packets"]

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


def _jit(fn):
    if not HAVE_NUMBA:
        return fn
    return numba.njit(cache=True, nogil=True, error_model="numpy")(fn)


@_jit
def _mix64(z):
    """SplitMix64 output function (a bijection of uint64)."""
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@_jit
def _uniform(state):
    """Advance the SplitMix64 state (uint64) and return (new state, a float64 in [0, 1) with 53 random bits)."""
    state = state + _GOLDEN
    return state, float(_mix64(state) >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@_jit
def _fresnel(cos_i, n1, n2):
    """Unpolarised Fresnel reflectance n1 → n2 at incidence cosine cos_i (1 beyond the critical angle)."""
    if n1 == n2:
        return 0.0
    sin_t2 = (n1 / n2) ** 2 * (1.0 - cos_i * cos_i)
    if sin_t2 >= 1.0:
        return 1.0
    cos_t = math.sqrt(max(1.0 - sin_t2, 1e-300))
    a_s, b_s = n1 * cos_i, n2 * cos_t
    a_p, b_p = n2 * cos_i, n1 * cos_t
    if a_s + b_s <= 0.0 or a_p + b_p <= 0.0:
        return 1.0
    r = 0.5 * (((a_s - b_s) / (a_s + b_s)) ** 2 + ((a_p - b_p) / (a_p + b_p)) ** 2)
    return min(max(r, 0.0), 1.0)


@_jit
def _cylinder_distance(x, y, z, ux, uy, uz, inside, cx, cy, R, zt, zb):
    """Distance [mm] to the inclusion surface and whether it is the side (see step_kernel.inclusion_distances)."""
    inf = math.inf
    dx, dy = x - cx, y - cy
    d_side = inf
    if not math.isinf(R):
        a = ux * ux + uy * uy
        if a > 1e-300:
            b = dx * ux + dy * uy
            c = dx * dx + dy * dy - R * R
            disc = b * b - a * c
            sq = math.sqrt(max(disc, 0.0))
            if inside:
                d_side = max((-b + sq) / a, 0.0)
            else:
                t_in = (-b - sq) / a
                z_in = z + uz * t_in
                if b < 0.0 and disc > 0.0 and t_in >= 0.0 and zt <= z_in <= zb:
                    d_side = t_in
    d_face = inf
    if not inside and uz != 0.0:
        if uz > 0.0 and z <= zt:
            t = (zt - z) / uz
            if (dx + ux * t) ** 2 + (dy + uy * t) ** 2 <= R * R:
                d_face = max(t, 0.0)
        elif uz < 0.0 and z >= zb:
            t = (zb - z) / uz
            if (dx + ux * t) ** 2 + (dy + uy * t) ** 2 <= R * R:
                d_face = max(t, 0.0)
    if d_side < d_face:
        return d_side, True
    return d_face, False


@_jit
def trace_packets(
    x0,
    y0,
    z0,
    ux0,
    uy0,
    uz0,
    w0,
    med0,
    wl0,
    bid0,
    key0,
    seed,
    mut,
    absorb_frac,
    gtab,
    ztop,
    zbot,
    n_ext,
    up,
    dn,
    first_layer,
    last_layer,
    zbot_layers,
    L,
    M,
    MX,
    INCL,
    ABOVE,
    BELOW,
    cyl,
    t_R,
    t_T,
    t_G,
    t_X,
    t_A,
    edges,
    t_rad,
    img_geom,
    t_img,
):
    """Trace every launched packet to its death and add its deposits to the tallies (float64, in place).

    Parameters
    ----------
    x0, y0, z0 : float64 (P,)
        Launch positions [mm]. ``ux0, uy0, uz0``: launch directions; ``w0``: weight after the specular loss.
    med0, wl0, bid0 : int64 (P,)
        Medium index, wavelength index and sub-run index of each packet.
    key0 : int
        Global index of the first packet (each packet's random stream is seeded with ``seed`` and its index).
    mut, absorb_frac, gtab, ztop, zbot : float64 (L·M,)
        Per-(wavelength, medium) μt [1/mm], μa/μt, g and the medium's top/bottom planes [mm].
    n_ext : float64 (L·(M+2),)
        Refractive index per medium including the ambient media.
    up, dn : int64 (L·M,)
        Neighbouring medium across the top / bottom plane. ``first_layer, last_layer``: int64 (L,).
    zbot_layers : float64 (L, N)
        Bottom depth [mm] of every layer (for the medium beside the inclusion's side).
    cyl : float64 (5,)
        x0, y0, radius, top, bottom of the inclusion [mm]; radius ≤ 0 means no inclusion.
    t_R, t_T, t_G, t_X : float64 (K·L,)
        Tallies per (sub-run, wavelength): diffuse reflectance, transmittance, roulette gain, lost weight.
    t_A : float64 (K·L·M,)
        Absorbed weight per (sub-run, wavelength, medium).
    edges, t_rad : float64 (B+1,), (K·L·B,)
        Radial bin edges [mm] and tally (``edges`` empty: no radial tally).
    img_geom, t_img : float64 (6,), (K·L·ny·nx,)
        x_lo, y_lo [mm], nx, ny, pixel width, pixel height [mm] of the image grid, and its tally (``t_img``
        empty: no image tally).

    Returns
    -------
    int
        Number of propagation steps taken (packet-steps).
    """
    inf = math.inf
    n_bins = edges.shape[0] - 1
    do_rad = n_bins > 0
    do_img = t_img.shape[0] > 0
    has_cyl = cyl[2] > 0.0
    cx, cy, cR, czt, czb = cyl[0], cyl[1], cyl[2], cyl[3], cyl[4]
    x_lo, y_lo = img_geom[0], img_geom[1]
    nx, ny = int(img_geom[2]), int(img_geom[3])
    pdx, pdy = img_geom[4], img_geom[5]
    seed_mix = _mix64(np.uint64(seed) * _GOLDEN + np.uint64(0x632BE59BD9B4E019))
    steps = 0
    for p in range(x0.shape[0]):
        state = _mix64(seed_mix ^ (np.uint64(key0 + p) * np.uint64(0xD1B54A32D192ED03)))
        x, y, z = x0[p], y0[p], z0[p]
        ux, uy, uz = ux0[p], uy0[p], uz0[p]
        w = w0[p]
        med = med0[p]
        wl = wl0[p]
        bl = bid0[p] * L + wl
        s = 0.0
        while w > 0.0:
            steps += 1
            idx = wl * M + med
            mt = mut[idx]
            if s <= 0.0:
                state, xi = _uniform(state)
                s = -math.log1p(-xi)
            step = s / mt if mt > 0.0 else inf
            # distance to the medium's own planes
            if uz > 0.0:
                d_b = max((zbot[idx] - z) / uz, 0.0)
            elif uz < 0.0:
                d_b = max((ztop[idx] - z) / uz, 0.0)
            else:
                d_b = inf
            kind = 0  # 0 plane (or a flat face from inside), 1 enter via face, 2 enter via side, 3 exit via side
            if has_cyl:
                inside = med == INCL
                d_c, is_side = _cylinder_distance(x, y, z, ux, uy, uz, inside, cx, cy, cR, czt, czb)
                if (d_c < d_b) if inside else (d_c <= d_b):
                    d_b = d_c
                    kind = 3 if inside else (2 if is_side else 1)
            hit = step > d_b
            travel = d_b if hit else step
            if not math.isfinite(travel):  # runs off to infinity (only in a medium with mut = 0)
                if uz > 0.0 and dn[idx] == BELOW:
                    t_T[bl] += w
                else:
                    t_X[bl] += w
                w = 0.0
                break
            x += ux * travel
            y += uy * travel
            z += uz * travel
            if not hit:
                s = 0.0
                # drop (implicit capture, MCML eq. 3.22)
                dA = w * absorb_frac[idx]
                w -= dA
                t_A[bl * M + med] += dA
                # spin: HG cosine (eq. 3.28) and direction update (eq. 3.30-3.31)
                g = gtab[idx]
                state, xi = _uniform(state)
                if abs(g) < 1e-6:
                    cos_t = 2.0 * xi - 1.0
                else:
                    tmp = (1.0 - g * g) / (1.0 - g + 2.0 * g * xi)
                    cos_t = (1.0 + g * g - tmp * tmp) / (2.0 * g)
                cos_t = min(max(cos_t, -1.0), 1.0)
                # uniform azimuth ψ without trigonometry: (a + ib)² / |a + ib|² for a point uniform in the unit
                # disc (rejection, von Neumann 1951) has cos ψ = (a² − b²)/r², sin ψ = 2ab/r²
                while True:
                    state, xa = _uniform(state)
                    state, xb = _uniform(state)
                    a, b = 2.0 * xa - 1.0, 2.0 * xb - 1.0
                    r2 = a * a + b * b
                    if 0.0 < r2 <= 1.0:
                        break
                cos_p, sin_p = (a * a - b * b) / r2, 2.0 * a * b / r2
                sin_t = math.sqrt(max(1.0 - cos_t * cos_t, 0.0))
                temp = math.sqrt(max(1.0 - uz * uz, 0.0))
                if temp < 1e-6:
                    ux, uy = sin_t * cos_p, sin_t * sin_p
                    uz = cos_t if uz >= 0.0 else -cos_t
                else:
                    nux = sin_t * (ux * uz * cos_p - uy * sin_p) / temp + ux * cos_t
                    nuy = sin_t * (uy * uz * cos_p + ux * sin_p) / temp + uy * cos_t
                    uz = -sin_t * cos_p * temp + uz * cos_t
                    ux, uy = nux, nuy
            else:
                if mt > 0.0:
                    s = (step - d_b) * mt  # unused dimensionless step (MCML eq. 3.18)
                sgn = 1.0 if uz > 0.0 else -1.0
                if kind == 0:
                    z = zbot[idx] if uz > 0.0 else ztop[idx]  # exactly on the plane
                    nb = up[idx] if uz < 0.0 else dn[idx]
                    mx, my, mz = 0.0, 0.0, sgn
                elif kind == 1:
                    nb = INCL
                    mx, my, mz = 0.0, 0.0, sgn
                else:
                    rx, ry = x - cx, y - cy
                    rn = math.sqrt(rx * rx + ry * ry)
                    if rn <= 0.0:
                        rn = 1.0
                    rx, ry = rx / rn, ry / rn
                    sg = 1.0 if ux * rx + uy * ry >= 0.0 else -1.0
                    mx, my, mz = sg * rx, sg * ry, 0.0
                    if kind == 2:
                        nb = INCL
                    else:  # the layer that holds depth z beside the inclusion
                        cnt = 0
                        for j in range(zbot_layers.shape[1]):
                            if z >= zbot_layers[wl, j]:
                                cnt += 1
                        nb = max(min(cnt, last_layer[wl]), first_layer[wl])
                n1 = n_ext[wl * MX + med]
                n2 = n_ext[wl * MX + nb]
                cos_i = min(max(ux * mx + uy * my + uz * mz, 0.0), 1.0)
                r = _fresnel(cos_i, n1, n2)
                state, xi = _uniform(state)
                if xi > r:  # transmit (MCML: ξ > R)
                    eta = n1 / n2
                    cos_tr = math.sqrt(max(1.0 - eta * eta * (1.0 - cos_i * cos_i), 0.0))
                    k_t = cos_tr - eta * cos_i
                    ux, uy, uz = eta * ux + k_t * mx, eta * uy + k_t * my, eta * uz + k_t * mz
                    if kind != 0:  # keep unit length after refraction about a tilted normal
                        nrm = math.sqrt(ux * ux + uy * uy + uz * uz)
                        ux, uy, uz = ux / nrm, uy / nrm, uz / nrm
                    med = nb
                    if nb == ABOVE:
                        t_R[bl] += w
                        if do_rad:
                            rho = math.sqrt(x * x + y * y)
                            ib = np.searchsorted(edges, rho, side="right") - 1
                            if 0 <= ib < n_bins:
                                t_rad[bl * n_bins + ib] += w
                        if do_img:
                            ix = int(math.floor((x - x_lo) / pdx))
                            iy = int(math.floor((y - y_lo) / pdy))
                            if 0 <= ix < nx and 0 <= iy < ny:
                                t_img[(bl * ny + iy) * nx + ix] += w
                        w = 0.0
                        break
                    if nb == BELOW:
                        t_T[bl] += w
                        w = 0.0
                        break
                else:
                    k_r = -2.0 * cos_i
                    ux, uy, uz = ux + k_r * mx, uy + k_r * my, uz + k_r * mz
                    if kind != 0:
                        nrm = math.sqrt(ux * ux + uy * uy + uz * uz)
                        ux, uy, uz = ux / nrm, uy / nrm, uz / nrm
            # Russian roulette (MCML §3.8)
            if 0.0 < w < WEIGHT_THRESHOLD:
                state, xi = _uniform(state)
                if xi <= ROULETTE_CHANCE:
                    t_G[bl] += w / ROULETTE_CHANCE - w
                    w = w / ROULETTE_CHANCE
                else:
                    t_G[bl] -= w
                    w = 0.0
    return steps
