"""Vectorised photon-packet transport (MCML scheme) — the inner loop of :func:`skinoptics.montecarlo.simulate`.

Every tensor here holds one entry per *packet*; a packet is one (photon, wavelength) pair, so photons and
wavelengths are traced together in one flat tensor. The medium of a packet is an integer: ``0..N-1`` the
layers, ``N`` the inclusion, ``N+1`` the ambient medium above and ``N+2`` the one below (terminal).

The physics follows Wang, Jacques & Zheng (1995), "MCML — Monte Carlo modeling of light transport in
multi-layered tissues", Comput. Methods Programs Biomed. 47:131-146 (section numbers below refer to the
MCML manual, Wang & Jacques 1992):

- step size from a dimensionless free path s = −ln ξ (§3.2, eq. 3.5), carried across boundaries: on a hit
  the unused part (s − d_b)·μt is kept and converted with the new medium's μt (§3.4, eq. 3.18-3.19);
- weight drop ΔW = W·μa/μt at each interaction (implicit capture, §3.6, eq. 3.22);
- Henyey-Greenstein deflection (§3.7, eq. 3.28) and MCML's direction update (eq. 3.30-3.31);
- Fresnel reflection/refraction with total internal reflection at every interface (§3.5, eq. 3.36), with
  statistical (all-or-none) splitting ("PARTIALREFLECTION 0");
- Russian roulette below W = 1e-4 with survival chance 0.1 (§3.8).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from ..fresnel import unpolarised

WEIGHT_THRESHOLD = 1e-4  # MCML "WEIGHT"
ROULETTE_CHANCE = 0.1  # MCML "CHANCE"
COSZERO = 1.0 - 1.0e-12  # MCML: cosine of ~1e-6 rad


def hg_cosine(g: Tensor, xi: Tensor) -> Tensor:
    """Sample cos θ from the Henyey-Greenstein phase function (MCML eq. 3.28).

    cos θ = (1 + g² − ((1 − g²)/(1 − g + 2gξ))²)/(2g) for g ≠ 0, and 2ξ − 1 for g = 0.
    """
    small = g.abs() < 1e-6
    gs = torch.where(small, torch.ones_like(g), g)
    tmp = (1.0 - gs * gs) / (1.0 - gs + 2.0 * gs * xi)
    cos_hg = (1.0 + gs * gs - tmp * tmp) / (2.0 * gs)
    cos_t = torch.where(small, 2.0 * xi - 1.0, cos_hg)
    return cos_t.clamp(-1.0, 1.0)


def spin(ux: Tensor, uy: Tensor, uz: Tensor, cos_t: Tensor, psi: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Rotate the direction (ux, uy, uz) by polar angle acos(cos_t) and azimuth psi (MCML eq. 3.30-3.31)."""
    sin_t = torch.sqrt((1.0 - cos_t * cos_t).clamp_min(0.0))
    cos_p = torch.cos(psi)
    sin_p = torch.sin(psi)
    temp = torch.sqrt((1.0 - uz * uz).clamp_min(0.0))
    # MCML tests |uz| > COSZERO = 1 − 1e-12; that threshold rounds to 1 in float32, so test sin θ instead
    near_axis = temp < (1e-6 if uz.dtype == torch.float64 else 1e-3)
    inv = 1.0 / torch.where(near_axis, torch.ones_like(temp), temp)
    nux = sin_t * (ux * uz * cos_p - uy * sin_p) * inv + ux * cos_t
    nuy = sin_t * (uy * uz * cos_p + ux * sin_p) * inv + uy * cos_t
    nuz = -sin_t * cos_p * temp + uz * cos_t
    sgn = torch.where(uz >= 0, torch.ones_like(uz), -torch.ones_like(uz))
    nux = torch.where(near_axis, sin_t * cos_p, nux)
    nuy = torch.where(near_axis, sin_t * sin_p, nuy)
    nuz = torch.where(near_axis, cos_t * sgn, nuz)
    return nux, nuy, nuz


def refract(ux, uy, uz, mx, my, mz, n1, n2, xi):
    """Fresnel reflect-or-refract a set of packets at a surface with unit normal m (pointing into n2).

    ``cos_i = u·m > 0``. Returns (new ux, uy, uz, transmitted mask). Reflection: u − 2(u·m)m; refraction
    (Snell, vector form): η u + (cos_t − η cos_i) m with η = n1/n2.
    """
    cos_i = (ux * mx + uy * my + uz * mz).clamp(0.0, 1.0)
    r = unpolarised(cos_i, n1, n2)
    trans = xi > r  # MCML: transmit if ξ > R (statistical splitting)
    eta = n1 / n2
    sin_t2 = eta * eta * (1.0 - cos_i * cos_i)
    cos_t = torch.sqrt((1.0 - sin_t2).clamp_min(0.0))
    k_t = cos_t - eta * cos_i
    tx, ty, tz = eta * ux + k_t * mx, eta * uy + k_t * my, eta * uz + k_t * mz
    k_r = -2.0 * cos_i
    rx, ry, rz = ux + k_r * mx, uy + k_r * my, uz + k_r * mz
    nux = torch.where(trans, tx, rx)
    nuy = torch.where(trans, ty, ry)
    nuz = torch.where(trans, tz, rz)
    return nux, nuy, nuz, trans


class Tables:
    """Per-(wavelength, medium) lookup tables, flattened as ``w*M + medium`` (M = N + 1 media)."""

    def __init__(self, mua, mus, g, n, thickness, n_above, n_below, inclusion_optics=None, inclusion_geom=None):
        L, N = mua.shape
        M = N + 1
        dev, dt = mua.device, mua.dtype
        self.L, self.N, self.M = L, N, M
        self.ABOVE, self.BELOW = N + 1, N + 2
        zbot = torch.cumsum(thickness, dim=-1)
        # shifted cumsum, so a semi-infinite last layer keeps a finite top (inf - inf would be NaN)
        ztop = torch.cat([torch.zeros_like(zbot[:, :1]), zbot[:, :-1]], dim=-1)
        if inclusion_optics is not None:
            i_mua, i_mus, i_g, i_n = inclusion_optics
            zt, zb = inclusion_geom
            i_zt = torch.full((L,), zt, dtype=dt, device=dev)
            i_zb = torch.full((L,), zb, dtype=dt, device=dev)
        else:
            i_mua = i_mus = torch.zeros(L, dtype=dt, device=dev)
            i_g = torch.zeros(L, dtype=dt, device=dev)
            i_n = torch.ones(L, dtype=dt, device=dev)
            i_zt = i_zb = torch.zeros(L, dtype=dt, device=dev)
        cat = lambda a, b: torch.cat([a, b[:, None]], dim=1)  # noqa: E731
        mua_m, mus_m, g_m, n_m = cat(mua, i_mua), cat(mus, i_mus), cat(g, i_g), cat(n, i_n)
        ztop_m, zbot_m = cat(ztop, i_zt), cat(zbot, i_zb)
        mut_m = mua_m + mus_m
        self.mua = mua_m.reshape(-1).contiguous()
        self.mus = mus_m.reshape(-1).contiguous()
        self.mut = mut_m.reshape(-1).contiguous()
        self.g = g_m.reshape(-1).contiguous()
        self.ztop = ztop_m.reshape(-1).contiguous()
        self.zbot = zbot_m.reshape(-1).contiguous()
        # albedo-complement: fraction absorbed at an interaction (0 where mut = 0: never interacts)
        safe = torch.where(mut_m > 0, mut_m, torch.ones_like(mut_m))
        self.absorb_frac = torch.where(mut_m > 0, mua_m / safe, torch.zeros_like(mua_m)).reshape(-1).contiguous()
        # refractive index of every medium incl. the ambient ones: (L, M + 2)
        self.n_ext = torch.cat([n_m, n_above[:, None], n_below[:, None]], dim=1).reshape(-1).contiguous()
        self.MX = M + 2
        # neighbours across the top / bottom plane, skipping zero-thickness layers (a zero-thickness layer is a
        # no-op by the project contract)
        th = thickness.detach().cpu()
        up = torch.empty(L, M, dtype=torch.long)
        dn = torch.empty(L, M, dtype=torch.long)
        first = torch.empty(L, dtype=torch.long)
        last = torch.empty(L, dtype=torch.long)
        for w in range(L):
            nz = [i for i in range(N) if float(th[w, i]) > 0]
            if not nz:
                raise ValueError("every layer has zero thickness")
            first[w], last[w] = nz[0], nz[-1]
            for i in range(N):
                above = [j for j in nz if j < i]
                below = [j for j in nz if j > i]
                up[w, i] = above[-1] if above else self.ABOVE
                dn[w, i] = below[0] if below else self.BELOW
            if inclusion_geom is not None:
                zt, zb = inclusion_geom
                zt_l = [float(x) for x in ztop[w].cpu()]
                zb_l = [float(x) for x in zbot[w].cpu()]
                # the layer just above the top face and just below the bottom face
                ab = [j for j in nz if zt_l[j] < zt <= zb_l[j]]
                be = [j for j in nz if zt_l[j] <= zb < zb_l[j]]
                up[w, N] = ab[0] if (ab and zt > 0) else self.ABOVE
                dn[w, N] = be[0] if be else self.BELOW
            else:
                up[w, N] = self.ABOVE
                dn[w, N] = self.BELOW
        self.up = up.to(dev).reshape(-1).contiguous()
        self.dn = dn.to(dev).reshape(-1).contiguous()
        self.first_layer = first.to(dev)
        self.last_layer = last.to(dev)
        self.zbot_layers = zbot.contiguous()  # (L, N), for "which layer holds depth z"

    def layer_at(self, wl: Tensor, z: Tensor) -> Tensor:
        """Index of the (non-empty) layer that holds depth z [mm] at wavelength index wl."""
        cnt = (z[:, None] >= self.zbot_layers[wl]).sum(1)
        cnt = torch.minimum(cnt, self.last_layer[wl])
        return torch.maximum(cnt, self.first_layer[wl])


def distance_to_planes(z, uz, ztop, zbot):
    """Distance [mm] along the direction to the top or bottom plane of the current medium (inf if uz = 0)."""
    inf = torch.full_like(z, math.inf)
    safe_uz = torch.where(uz == 0, torch.ones_like(uz), uz)
    d = torch.where(uz > 0, (zbot - z) / safe_uz, torch.where(uz < 0, (ztop - z) / safe_uz, inf))
    return d.clamp_min(0.0)


def inclusion_distances(x, y, z, ux, uy, uz, inside, cyl):
    """Distance [mm] to the cylinder surface and the kind of hit.

    For packets outside (in a layer): the entry distance through the top face, the bottom face or the side
    (inf if the ray misses). For packets inside: the exit distance through the side only (the flat faces are
    handled as the medium's own planes). Returns (distance, is_side).
    """
    x0, y0, R, zt, zb = cyl
    inf = torch.full_like(z, math.inf)
    dx, dy = x - x0, y - y0
    safe_uz = torch.where(uz == 0, torch.ones_like(uz), uz)
    if math.isinf(R):
        d_side = inf
    else:
        a = ux * ux + uy * uy
        b = dx * ux + dy * uy
        c = dx * dx + dy * dy - R * R
        disc = b * b - a * c
        has_a = a > 1e-300
        safe_a = torch.where(has_a, a, torch.ones_like(a))
        sq = torch.sqrt(disc.clamp_min(0.0))
        t_in = (-b - sq) / safe_a
        t_out = ((-b + sq) / safe_a).clamp_min(0.0)
        z_in = z + uz * t_in
        ok_in = has_a & (b < 0) & (disc > 0) & (t_in >= 0) & (z_in >= zt) & (z_in <= zb)
        d_side_out = torch.where(has_a, t_out, inf)
        d_side_in = torch.where(ok_in, t_in, inf)
        d_side = torch.where(inside, d_side_out, d_side_in)
    # flat faces (entry only, from outside)
    t_top = (zt - z) / safe_uz
    t_bot = (zb - z) / safe_uz
    r2_top = (dx + ux * t_top) ** 2 + (dy + uy * t_top) ** 2
    r2_bot = (dx + ux * t_bot) ** 2 + (dy + uy * t_bot) ** 2
    ok_top = (~inside) & (uz > 0) & (z <= zt) & (r2_top <= R * R)
    ok_bot = (~inside) & (uz < 0) & (z >= zb) & (r2_bot <= R * R)
    d_face = torch.minimum(
        torch.where(ok_top, t_top.clamp_min(0.0), inf), torch.where(ok_bot, t_bot.clamp_min(0.0), inf)
    )
    d_face = torch.where(inside, inf, d_face)
    is_side = d_side < d_face
    return torch.minimum(d_side, d_face), is_side
