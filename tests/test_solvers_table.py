"""Tabulated forward model (:mod:`skinoptics.solvers.table`, issue 13): exactness for multilinear functions, the
second-order error bound on random stacks solved by the KM solver, and the renderer's ``table_levels`` mode."""

import torch

from skinoptics import solvers
from skinoptics.solvers.table import axis_nodes, interpolate_dense, interpolate_sparse
from skinoptics.tissue import OpticalProperties

F64 = torch.float64


def test_multilinear_functions_are_reproduced_exactly():
    g = torch.Generator().manual_seed(0)
    nodes = [
        torch.tensor([0.0, 0.3, 1.0], dtype=F64),
        torch.linspace(-1, 2, 5, dtype=F64),
        torch.tensor([0.5], dtype=F64),
    ]  # non-uniform, uniform, constant
    f = lambda p: torch.stack(
        [
            1 + 2 * p[:, 0] - p[:, 1] + 3 * p[:, 0] * p[:, 1],  # noqa: E731
            p[:, 0] * p[:, 1] * p[:, 2],
        ],
        -1,
    )
    x = torch.stack(
        [
            torch.rand(50, generator=g, dtype=F64),
            torch.rand(50, generator=g, dtype=F64) * 3 - 1,
            torch.full((50,), 0.5, dtype=F64),
        ],
        -1,
    )
    grid = torch.cartesian_prod(*nodes)
    dense = interpolate_dense(f(grid).reshape(3, 5, 1, 2), x, nodes)
    sparse, n_nodes = interpolate_sparse(f, x, nodes)
    assert torch.allclose(dense, f(x), atol=1e-13) and torch.allclose(sparse, f(x), atol=1e-13)
    assert n_nodes <= 3 * 5


def test_axis_nodes():
    assert torch.equal(axis_nodes(torch.tensor([0.0, 1.0, 1.0, 0.5]), 2), torch.tensor([0.0, 0.5, 1.0]))
    nd = axis_nodes(torch.linspace(0, 1, 100), 5)
    assert nd.numel() == 5 and float(nd[0]) == 0.0 and float(nd[-1]) == 1.0


def _rd(x, base):
    """Rd of 3 random stacks where x[:, 0] scales mua of layer 1 and x[:, 1] is the thickness of layer 0 [mm]."""
    mua, mus, g, n, th = (t.unsqueeze(0).expand(x.shape[0], *t.shape).clone() for t in base)
    mua[..., 1] = mua[..., 1] * x[:, 0, None, None]
    th[..., 0] = x[:, 1, None, None]
    props = OpticalProperties.from_tensors(mua, mus, g, n, th)
    return solvers.reflectance(props, "km-calibrated").diffuse.reshape(x.shape[0], -1)


def test_table_error_within_second_order_bound_on_random_stacks():
    g = torch.Generator().manual_seed(1)
    S, L, N = 3, 4, 4
    base = (
        torch.rand(S * L, 1, N, generator=g, dtype=F64).reshape(S, L, N) * 3 + 0.05,
        torch.rand(S, L, N, generator=g, dtype=F64) * 30 + 5,
        torch.full((S, L, N), 0.85, dtype=F64),
        torch.full((S, L, N), 1.4, dtype=F64),
        torch.cat(
            [
                torch.rand(S, L, N - 1, generator=g, dtype=F64) * 0.2 + 0.01,
                torch.full((S, L, 1), float("inf"), dtype=F64),
            ],
            -1,
        ),
    )
    lo, hi, k = torch.tensor([0.2, 0.005], dtype=F64), torch.tensor([5.0, 0.15], dtype=F64), 9
    nodes = [torch.linspace(float(lo[j]), float(hi[j]), k, dtype=F64) for j in range(2)]
    x = lo + (hi - lo) * torch.rand(400, 2, generator=g, dtype=F64)
    approx, _ = interpolate_sparse(lambda p: _rd(p, base), x, nodes)
    err = (approx - _rd(x, base)).abs().amax(0)  # per stack and wavelength
    # bound (h_1² max|f_11| + h_2² max|f_22|) / 8, second derivatives by central differences on a 4× finer grid
    fine = [torch.linspace(float(lo[j]), float(hi[j]), 4 * (k - 1) + 1, dtype=F64) for j in range(2)]
    f = _rd(torch.cartesian_prod(*fine), base).reshape(len(fine[0]), len(fine[1]), -1)
    d = [(float(fine[j][1] - fine[j][0])) for j in range(2)]
    f11 = (f[2:] - 2 * f[1:-1] + f[:-2]).abs().amax((0, 1)) / d[0] ** 2
    f22 = (f[:, 2:] - 2 * f[:, 1:-1] + f[:, :-2]).abs().amax((0, 1)) / d[1] ** 2
    h = [float(nodes[j][1] - nodes[j][0]) for j in range(2)]
    bound = (h[0] ** 2 * f11 + h[1] ** 2 * f22) / 8
    assert bool((err <= 1.1 * bound).all()), (err / bound).max()
    assert float(err.max()) > 1e-6  # the table is not exact here


def test_render_table_mode_close_to_exact():
    from skinoptics.imaging import disk_mask
    from skinoptics.imaging.scene import reflectance_image
    from skinoptics.tissue import load_phantom

    model = load_phantom("vct-derma-model2")
    wl = torch.tensor([450.0, 550.0, 650.0], dtype=F64)
    g = torch.Generator().manual_seed(2)
    smooth = lambda lo, hi: (
        lo
        + (hi - lo)
        * torch.nn.functional.interpolate(  # noqa: E731
            torch.rand(1, 1, 4, 4, generator=g, dtype=F64), size=(64, 64), mode="bilinear", align_corners=True
        )[:, 0]
    )
    maps = {
        "epidermal_melanin": smooth(0.01, 0.06),
        "blood": smooth(0.01, 0.05),
        "lesion_mask": disk_mask((64, 64), 0.05, 1.0)[:, 0],
    }
    exact = reflectance_image(model, wl, maps, method="km-calibrated", lesion_depth_mm=0.1)
    table = reflectance_image(model, wl, maps, method="km-calibrated", lesion_depth_mm=0.1, table_levels=33)
    assert table.stats["table_axes"]["lesion_mask"] == int(torch.unique(maps["lesion_mask"]).numel())  # exact axis
    assert table.stats["table_nodes_solved"] < 64 * 64
    err = (table.diffuse - exact.diffuse).abs()
    assert float(err.max()) < 1e-4 and float(err.max()) > 0  # the 1e-4 Rd bar of issue 13
    assert torch.allclose(table.specular, exact.specular, atol=1e-12)
