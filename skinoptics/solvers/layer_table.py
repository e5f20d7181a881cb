"""The tabulated layer operators of :mod:`skinoptics.solvers.adding_table`: the K-direction stream grid, the table's
generator (doubling of :mod:`skinoptics.solvers.adding_doubling`), loading, tricubic interpolation with the exact
ballistic part and energy renormalisation, and the exact single-scatter correction (the method is described in the
:mod:`skinoptics.solvers.adding_table` docstring).

Optical inputs are dimensionless: single-scattering albedo a = μs/(μa + μs), optical thickness τ = (μa + μs)·d
(μ in [1/mm], d in [mm]) and the HG anisotropy g; operator shapes are ``(M, K, K)`` and ``(M, K)`` for M layers.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import torch
from torch import Tensor

from ..numerics import gauss_legendre
from ._common import phi1
from .adding_doubling import double_each, doubled_layer, legendre_polynomials

__all__ = [
    "stream_grid",
    "layer_operators_by_doubling",
    "build_table",
    "load_table",
    "LayerTable",
    "layer_operators",
    "single_scatter_correction",
    "scaled_variables",
    "unscaled_variables",
    "TABLE_FILE",
]

_SOURCE = "adding_table"

#: The shipped table (``python fitting/adding_table.py`` writes it; provenance inside).
TABLE_FILE = Path(__file__).resolve().parents[1] / "data" / "adding_table_k6.pt"
#: Starting optical thickness (over μ_min) of the doubling that generates the table.
GENERATOR_THIN = 1e-7


def stream_grid(K: int, dtype=torch.float64, device=None) -> tuple[Tensor, Tensor, Tensor]:
    """The K directions of a layer and their cells.

    Returns
    -------
    mu : Tensor ``(K,)``
        Gauss-Legendre direction cosines on [0, 1], ascending.
    W : Tensor ``(K,)``
        Lambertian flux weights 2 μ_k w_k (Σ W = 1).
    cells : Tensor ``(K, 2)``
        The sin²θ interval ``[lo, hi]`` of each direction's cell, each W_k wide, tiling [0, 1] from the most normal
        direction (largest μ, at sin²θ = 0) outwards.
    """
    x, w = gauss_legendre(K)
    mu = torch.as_tensor((x + 1) / 2, dtype=dtype, device=device)
    W = mu * torch.as_tensor(w, dtype=dtype, device=device)
    W = W / W.sum()
    hi = torch.cumsum(W.flip(0), 0)
    hi = hi / hi[-1]
    lo = torch.cat([hi.new_zeros(1), hi[:-1]])
    return mu, W, torch.stack([lo, hi], -1).flip(0)


def layer_operators_by_doubling(a: Tensor, tau: Tensor, g: Tensor, K: int, thin: float = 1e-9):
    """Operators of homogeneous HG layers by doubling from a thin layer (the table's generator, and the
    reference of its tests).

    Parameters
    ----------
    a, tau, g : Tensor ``(*shape)``
        Albedo [0, 1], optical thickness (μa + μs)·d ≥ 0 (finite) and HG asymmetry, float64 recommended.
    K : int
        Directions per hemisphere.

    Returns
    -------
    R, T, Rc, Tc, E
        As :func:`skinoptics.solvers.adding_doubling.doubled_layer`: ``(*shape, K, K)`` ×2, ``(*shape, K)`` ×2,
        ``(*shape)``.
    """
    mu, W, _ = stream_grid(K, tau.dtype, tau.device)
    ex = torch.ones(K, dtype=torch.bool, device=tau.device)
    return doubled_layer(mu, W, ex, a, tau, g, 2 * K, thin)


def scaled_variables(a: Tensor, tau: Tensor, g: Tensor, K: int) -> tuple[Tensor, Tensor]:
    """δ-M scaled albedo a' = a(1 − f)/(1 − a f) and optical thickness τ' = (1 − a f) τ, f = g^{2K}."""
    f = g ** (2 * K)
    return a * (1 - f) / (1 - a * f), (1 - a * f) * tau


def unscaled_variables(a_s: Tensor, tau_s: Tensor, g: Tensor, K: int) -> tuple[Tensor, Tensor]:
    """Inverse of :func:`scaled_variables`: (a', τ', g) → (a, τ)."""
    f = g ** (2 * K)
    a = a_s / (1 - f + a_s * f)
    return a, tau_s / (1 - a * f)


def build_table(K: int, a_nodes: Tensor, tau_nodes: Tensor, g_nodes: Tensor) -> Tensor:
    """The scattered parts of the layer operators on a grid of scaled albedo a', scaled optical thickness τ' and g,
    ``(Na, Nτ, Ng, K(K + 1) + 3K + 1)`` float64.

    Per node: R and T − diag(e^{−τ'/μ}) divided by the outgoing flux weight, ``R_ij / W_i`` (symmetric by
    reciprocity, so only the upper triangle, ``K(K + 1)/2`` values each, row-major), Rc ``(K)``, Tc ``(K)``, then the
    absorbed fraction per incident direction ``1 − Σ_out (R + T)`` ``(K)`` and of the collimated beam
    ``1 − Σ (Rc + Tc) − e^{−τ'}`` ``(1)``; computed by :func:`layer_operators_by_doubling` in float64. (The symmetric
    form keeps the float64 table small enough for a core's cache, which the interpolation's gathers need.)
    """
    A, Tn, G = torch.meshgrid(a_nodes.double(), tau_nodes.double(), g_nodes.double(), indexing="ij")
    a, tau = unscaled_variables(A, Tn, G, K)
    # one τ' node at a time: the doubling count is set by the thickest layer of a call, and doubling a thinner one
    # from a needlessly thin start amplifies its rounding (2^n_d · 1e-16)
    # (a starting thickness of 1e-7 μ_min balances the O(δ) start error and the rounding: both ≲ 1e-7)
    ops = [
        layer_operators_by_doubling(a[:, j], tau[:, j], G[:, j], K, thin=GENERATOR_THIN)
        for j in range(tau_nodes.numel())
    ]
    R, T, Rc, Tc, E = (torch.stack([o[i] for o in ops], 1) for i in range(5))
    mu, _, _ = stream_grid(K)
    lossless = (A == 1).unsqueeze(-1)  # exactly non-absorbing: zero, not the doubling's rounding
    absorbed = torch.where(lossless, 0.0, 1 - (R + T).sum(-2))
    absorbed_c = torch.where(lossless[..., 0], 0.0, 1 - (Rc + Tc).sum(-1) - E)
    T = T - torch.diag_embed(torch.exp(-Tn.unsqueeze(-1) / mu))
    _, W, _ = stream_grid(K)
    iu = torch.triu_indices(K, K)
    sym = []
    for M in (R, T):
        S = M / W[:, None]
        asym = float((S - S.transpose(-1, -2)).abs().max())
        if asym > 1e-9 * max(float(S.abs().max()), 1e-300):
            raise RuntimeError(f"build_table: reciprocity violated by {asym:.2e}; the symmetric storage needs it")
        sym.append(((S + S.transpose(-1, -2)) / 2)[..., iu[0], iu[1]])
    return torch.cat([sym[0], sym[1], Rc, Tc, absorbed, absorbed_c[..., None]], -1)


@lru_cache(maxsize=8)
def _full_index(K: int) -> Tensor:
    """For each of the K·K entries (row-major), its position in the upper triangle storage of :func:`build_table`."""
    iu = torch.triu_indices(K, K)
    pos = torch.empty(K, K, dtype=torch.long)
    pos[iu[0], iu[1]] = torch.arange(iu.shape[1])
    pos[iu[1], iu[0]] = torch.arange(iu.shape[1])
    return pos.reshape(-1)


class LayerTable:
    """A loaded table of layer operators (:func:`load_table`).

    Attributes
    ----------
    K : int
        Directions per hemisphere.
    a_nodes, tau_nodes, g_nodes : Tensor
        Increasing nodes of the albedo [0, 1], optical thickness [0, τ0] and HG asymmetry axes (float64).
    values : Tensor ``(Na, Nτ, Ng, 2K² + 2K)``
        See :func:`build_table`.
    provenance : dict
        Generator command, grid description, K, code version.
    points : tuple of 3 int
        Interpolation nodes per axis (a', τ', g): 2 multilinear, 4 piecewise cubic (Lagrange).
    """

    def __init__(self, K, a_nodes, tau_nodes, g_nodes, values, provenance, points=(4, 4, 4)):
        self.K = int(K)
        self.points = tuple(int(p) for p in points)
        self.a_nodes, self.tau_nodes, self.g_nodes = a_nodes, tau_nodes, g_nodes
        self.values = values
        self.provenance = provenance
        self._cache: dict = {}

    @property
    def tau0(self) -> float:
        return float(self.tau_nodes[-1])

    @property
    def g_range(self) -> tuple[float, float]:
        return float(self.g_nodes[0]), float(self.g_nodes[-1])

    def on(self, dtype, device):
        """Nodes and values converted to ``dtype`` on ``device`` (cached)."""
        key = (dtype, str(device))
        if key not in self._cache:
            self._cache[key] = tuple(
                x.to(dtype=dtype, device=device) for x in (self.a_nodes, self.tau_nodes, self.g_nodes, self.values)
            )
        return self._cache[key]


@lru_cache(maxsize=4)
def load_table(path: str | None = None) -> LayerTable:
    """Read a table file written by ``fitting/adding_table.py`` (default :data:`TABLE_FILE`)."""
    p = Path(path) if path is not None else TABLE_FILE
    if not p.exists():
        raise FileNotFoundError(f"{_SOURCE}: table {p} is missing; make it with `python fitting/adding_table.py`")
    d = torch.load(p, map_location="cpu", weights_only=True)
    return LayerTable(d["K"], d["a_nodes"], d["tau_nodes"], d["g_nodes"], d["values"].double(), d["provenance"])


def _stencil(x: Tensor, nodes: Tensor, points: int) -> tuple[Tensor, Tensor]:
    """Lagrange interpolation stencil of ``points`` nodes around each sample (shifted inward at the ends).

    Returns the node indices ``(n, points)`` and the weights ``(n, points)`` (Σ = 1; differentiable in ``x``).
    """
    k = nodes.numel()
    i0 = (torch.searchsorted(nodes, x.detach().contiguous(), right=True) - 1).clamp(0, k - 2)
    first = (i0 - (points // 2 - 1)).clamp(0, k - points)
    idx = first.unsqueeze(-1) + torch.arange(points, device=x.device)
    xn = nodes[idx]  # (n, p)
    w = []
    for j in range(points):
        wj = torch.ones_like(x)
        for m in range(points):
            if m != j:
                wj = wj * (x - xn[:, m]) / (xn[:, j] - xn[:, m])
        w.append(wj)
    return idx, torch.stack(w, -1)


#: Samples interpolated at once (bounds the gathered ``(chunk, 64, C)`` temporary to a few MB).
INTERP_CHUNK = 512


def _interpolate(table: LayerTable, a: Tensor, tau: Tensor, g: Tensor) -> Tensor:
    """Piecewise-Lagrange interpolation (``table.points`` nodes per axis) of the table values at ``(n,)``
    samples → ``(n, C)`` (differentiable in the samples).

    The g stencil's nodes are consecutive rows of the table, so each (a', τ') pair of the stencil is a contiguous
    ``(points_g · C)`` window: one gather of all windows of a sample and one batched product with its weights.
    """
    an, tn, gn, vals = table.on(a.dtype, a.device)
    pa, pt, pg = table.points
    Nt, Ng, C = tn.numel(), gn.numel(), vals.shape[-1]
    rows = vals.numel() // C
    windows = vals.reshape(-1).as_strided((rows - pg + 1, pg * C), (C, 1))
    outs = []
    for c0 in range(0, a.numel(), INTERP_CHUNK):
        sl = slice(c0, c0 + INTERP_CHUNK)
        ia, wa = _stencil(a[sl], an, pa)
        it, wt = _stencil(tau[sl], tn, pt)
        ig, wg = _stencil(g[sl], gn, pg)
        r = ((ia[:, :, None] * Nt + it[:, None, :]) * Ng + ig[:, :1, None]).reshape(-1)  # (m·pa·pt,)
        w = (wa[:, :, None, None] * wt[:, None, :, None] * wg[:, None, None, :]).reshape(-1, 1, pa * pt * pg)
        outs.append(torch.bmm(w, windows[r].view(w.shape[0], pa * pt * pg, C)).squeeze(1))
    return torch.cat(outs) if len(outs) > 1 else outs[0]


def _renormalise(scattered: Tensor, target: Tensor) -> Tensor:
    """Scale ``scattered`` ``(..., M, K)`` column-wise so that its column sums equal ``target`` ``(..., K)``
    (left as is where a column is empty: the layer is then transparent in that direction)."""
    s = scattered.sum(-2)
    ok = s > 1e-300
    s_safe = torch.where(ok, s, torch.ones_like(s))
    return scattered * torch.where(ok, target / s_safe, torch.ones_like(s)).unsqueeze(-2)


def layer_operators(table: LayerTable, a: Tensor, tau: Tensor, g: Tensor, exact_single: bool = True):
    """Operators of ``(n,)`` layers from the table, doubling the thick ones (module docstring).

    The interpolated scattered parts are rescaled per incident direction so that reflection + transmission +
    absorption = 1 exactly with the exact ballistic terms (interpolating the absorbed fraction keeps a
    non-absorbing layer exactly non-absorbing, which the doubling of thick layers needs).

    Parameters
    ----------
    a, tau, g : Tensor ``(n,)``
        Albedo, optical thickness (μa + μs)·d (finite, ≥ 0), HG asymmetry (inside the table's g range).
    exact_single : bool
        Apply :func:`single_scatter_correction` to the beam's reflected source (default).

    Returns
    -------
    R, T ``(n, K, K)``, Rc, Tc ``(n, K)``, E ``(n,)``
    """
    K = table.K
    tau0 = table.tau0
    dt, dev = tau.dtype, tau.device
    a_s, tau_s = scaled_variables(a, tau, g, K)
    with torch.no_grad():
        ratio = (tau_s / tau0).clamp_min(1.0)
        m = torch.ceil(torch.log2(ratio) - 1e-12).clamp_min(0).to(torch.long)
        m = torch.where(tau_s > tau0, m.clamp_min(1), torch.zeros_like(m))
    tau_r = tau_s * torch.ldexp(torch.ones_like(tau_s), -m)
    v = _interpolate(table, a_s, tau_r, g)
    mu, W, _ = stream_grid(K, dt, dev)
    KK = K * (K + 1) // 2
    ball = torch.exp(-tau_r.unsqueeze(-1) / mu)  # (n, K)
    E = torch.exp(-tau_r)
    absorbed = v[:, 2 * KK + 2 * K : 2 * KK + 3 * K]
    absorbed_c = v[:, -1]
    full = _full_index(K).to(dev)
    Wout = W[:, None]
    RT = torch.cat([v[:, full].reshape(-1, K, K) * Wout, v[:, KK + full].reshape(-1, K, K) * Wout], -2)
    # the scattered totals (1 − e^{−τ'/μ} by expm1, no cancellation in thin layers) minus the interpolated absorbed
    # fraction; in a thick layer of albedo ~1e-6 the interpolation error (~1e-7) of the absorbed fraction exceeds
    # the scattered part and made it, and Rd, negative: a scattered total is ≥ 0
    RT = _renormalise(RT, (-torch.expm1(-tau_r.unsqueeze(-1) / mu) - absorbed).clamp_min(0.0))
    RTc = _renormalise(v[:, 2 * KK : 2 * KK + 2 * K, None], (-torch.expm1(-tau_r) - absorbed_c).clamp_min(0.0)[:, None])
    RTc = RTc[..., 0]
    R, T = RT[:, :K], RT[:, K:] + torch.diag_embed(ball)
    Rc, Tc = RTc[:, :K], RTc[:, K:]
    # doubled m times each, stopping once opaque (a semi-infinite layer after a few dozen instead of ~45 doublings)
    R, T, Rc, Tc, E = double_each(R, T, Rc, Tc, E, m)
    if exact_single:
        Rc, Tc = single_scatter_correction(Rc, Tc, a, tau_s, g, K)
    return R, T, Rc, Tc, E


def single_scatter_correction(Rc: Tensor, Tc: Tensor, a: Tensor, tau_s: Tensor, g: Tensor, K: int):
    """Replace the δ-M single scattering of the collimated beam back out of a layer by the exact HG one.

    The beam is normal, so the azimuth-averaged phase function from it is the Henyey-Greenstein function itself,
    h(−μ) = (1 − g²)/(1 + g² + 2gμ)^{3/2} (normalised so that ½∫h dμ = 1); δ-M with 2K terms distorts its backward
    lobe, which carries a large share of Rd above absorbing layers. As in the TMS method (Nakajima & Tanaka 1988,
    J. Quant. Spectrosc. Radiat. Transfer 40:51) the singly scattered flux is computed in the δ-M scaled medium with
    the exact phase function, a/(1 − a f) h(−μ_i) W_i/(4μ_i) τ' φ₁(τ'(1 + 1/μ_i)), and the truncated one is
    subtracted. The forward (transmitted) side is left to δ-M (its forward peak is the scaled beam). Both vectors are
    then rescaled to the δ-M total Σ(Rc + Tc), so the layer's diffuse source, and with it the energy balance of each
    layer, is unchanged (a non-absorbing layer stays non-absorbing).

    Parameters
    ----------
    Rc, Tc : Tensor ``(n, K)``
        The layer's collimated-source vectors (δ-M).
    a, tau_s, g : Tensor ``(n,)``
        Unscaled albedo, δ-M scaled optical thickness τ', HG asymmetry.

    Returns
    -------
    Rc, Tc : Tensor ``(n, K)``
    """
    dt, dev = Rc.dtype, Rc.device
    mu, W, _ = stream_grid(K, dt, dev)
    Lmax = 2 * K
    f = g**Lmax
    ls = torch.arange(Lmax, dtype=dt, device=dev)
    powers = [torch.ones_like(g)]
    for _ in range(Lmax - 1):  # g^l by products: finite gradient at g = 0 (unlike g ** 0)
        powers.append(powers[-1] * g)
    chi = (torch.stack(powers, -1) - f.unsqueeze(-1)) / (1 - f).unsqueeze(-1)
    c = (2 * ls + 1) * chi  # (n, Lmax)
    P = legendre_polynomials(mu, Lmax)  # (K, Lmax)
    sign = (-1.0) ** ls
    h_same = c @ P.T  # truncated phase function from μ0 = 1 into +μ_i and −μ_i (P_l(1) = 1)
    h_opp = (c * sign) @ P.T
    norm = ((h_same + h_opp) * (W / (2 * mu))).sum(-1, keepdim=True) / 2  # as the doubling normalises it
    norm = torch.where(norm > 0, norm, torch.ones_like(norm))
    a_s = a * (1 - f) / (1 - a * f)
    g_ = g.unsqueeze(-1)
    h_hg = (1 - g_**2) / (1 + g_**2 + 2 * g_ * mu) ** 1.5  # exact, scattering angle cos Θ = −μ_i
    att = W / (4 * mu) * tau_s.unsqueeze(-1) * phi1(tau_s.unsqueeze(-1) * (1 + 1 / mu))
    delta = ((a / (1 - a * f)).unsqueeze(-1) * h_hg - a_s.unsqueeze(-1) * h_opp / norm) * att
    total = (Rc + Tc).sum(-1, keepdim=True)
    new_total = total + delta.sum(-1, keepdim=True)
    ok = (total > 1e-12) & (new_total > 1e-12)  # below: a layer that scatters nothing worth correcting
    scale = torch.where(ok, total / torch.where(ok, new_total, torch.ones_like(new_total)), torch.ones_like(total))
    Rc = torch.where(ok, (Rc + delta) * scale, Rc)
    return Rc, torch.where(ok, Tc * scale, Tc)
