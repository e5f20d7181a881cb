"""``skinoptics fit``: chromophore maps from a PNG (e.g. made by ``skinoptics render``) or a CSV of spectra.

* PNG → per-pixel maps written to an ``.npz`` (one ``(H, W)`` array per parameter, its ``std_…`` and
  ``identifiable_…``, plus ``rmse``), and a summary table on stdout. The camera is rebuilt from the same options as
  ``skinoptics render`` (sensitivities, illuminant, colour correction, exposure, response, wavelength grid). The
  pixel-wise fit ignores the lateral light spread and lens blur.
* CSV → one row per spectrum with the parameters, their std, identifiability flags and the RMSE. Reflectance
  columns are those named ``R<nm>`` or ``<nm>`` (ISSA style); other columns are ignored.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import numpy as np

from .. import solvers
from ..errors import SkinOpticsError, ValidationError
from .options import name_list

__all__ = ["add_parser", "run", "read_spectra_csv"]

_SRC = "skinoptics fit"


def read_spectra_csv(path) -> tuple[np.ndarray, np.ndarray]:
    """Read ``(wavelengths (L,) [nm], spectra (N, L))`` from a CSV with ``R<nm>``/``<nm>`` columns (``#`` comments).

    Reflectance is a fraction in [0, 1] (not percent). Raises :class:`ValidationError` naming the file, the row
    (data row and file line), the column, the value and the allowed range for a short row, a value that is not a
    number, or a value outside [0, 1].
    """
    src = f"{_SRC}: {path}"
    with open(path, newline="") as fh:
        kept = [(n, line) for n, line in enumerate(fh, 1) if not line.lstrip().startswith("#")]
    rows = [(n, r) for (n, _), r in zip(kept, csv.reader(line for _, line in kept)) if any(c.strip() for c in r)]
    if len(rows) < 2:
        raise ValidationError("csv", str(path), "a header row and at least one spectrum", source=src)
    head = rows[0][1]
    cols, wl = [], []
    for i, h in enumerate(head):
        name = h.strip()
        num = name[1:] if name[:1] in ("R", "r") else name
        try:
            v = float(num)
        except ValueError:
            continue
        cols.append(i)
        wl.append(v)
    if not cols:
        raise ValidationError("csv header", ",".join(head[:5]), "columns named R<nm> or <nm>", source=src)
    data = np.empty((len(rows) - 1, len(cols)))
    for k, (line, r) in enumerate(rows[1:]):
        where = f"row {k + 1} (line {line})"
        if len(r) <= cols[-1]:
            raise ValidationError(where, f"{len(r)} columns", f"{len(head)} columns, as the header", source=src)
        for j, i in enumerate(cols):
            field = f"{where}, column {head[i].strip()!r}"
            try:
                v = float(r[i])
            except ValueError:
                raise ValidationError(field, r[i], "a number: reflectance in [0, 1]", source=src) from None
            if not 0.0 <= v <= 1.0:  # NaN fails too
                raise ValidationError(field, v, "[0, 1] (reflectance as a fraction, not percent)", source=src)
            data[k, j] = v
    return np.array(wl), data


def add_parser(subparsers):
    """Register ``skinoptics fit`` on an argparse sub-parser collection."""
    p = subparsers.add_parser(
        "fit",
        help="recover chromophore maps from an image or spectra",
        description="Invert the layered skin model (skinoptics.inversion): a PNG (camera image, e.g. from "
        "`skinoptics render`) gives per-pixel maps (.npz); a CSV of reflectance spectra gives one row "
        "per spectrum (.csv). Parameters not freed keep the phantom's values.",
    )
    p.add_argument("input", metavar="INPUT.png|INPUT.csv", help="8-bit sRGB PNG or CSV of spectra")
    p.add_argument(
        "-o",
        "--output",
        required=True,
        metavar="OUT.npz|OUT.csv",
        help="output: .npz of maps for a PNG, .csv for spectra",
    )
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    p.add_argument("--phantom", default="vct-derma-model2", help="phantom name or .toml (default vct-derma-model2)")
    p.add_argument(
        "--lesion",
        metavar="TYPE",
        help="compose a library lesion type into the phantom: frees dej_melanin, dermal_melanin, lesion_blood, "
        "collagen_scattering (skinoptics.inversion.lesion), mapped with their std",
    )
    p.add_argument(
        "--free",
        default=None,
        metavar="A,B,...",
        help="free parameters (default: epidermal_melanin,blood for images; epidermal_melanin,blood,so2 for spectra)",
    )
    p.add_argument(
        "--solver",
        choices=solvers.image_solvers(),
        default=solvers.DEFAULT_IMAGE_SOLVER,
        help=f"analytic solver (default {solvers.DEFAULT_IMAGE_SOLVER}): "
        + solvers.describe_solvers(solvers.image_solvers()),
    )
    p.add_argument("--illumination", choices=("collimated", "diffuse"), default="collimated")
    p.add_argument(
        "--specular",
        default=None,
        help="excluded | included | polarised | weight in [0,1] (default: polarised for images, excluded for spectra)",
    )
    p.add_argument("--noise-sigma", type=float, default=None, help="data noise std (reflectance or image units)")
    p.add_argument("--starts", type=int, default=2, help="look-up starts per sample (default 2)")
    p.add_argument("--max-iter", type=int, default=30)
    p.add_argument("--tv-weight", type=float, default=0.0, help="total-variation weight (images)")
    p.add_argument("--progress", action="store_true", help="show a progress bar")
    g = p.add_argument_group("camera (PNG input; same meaning as in `skinoptics render`)")
    g.add_argument("--camera", metavar="NAME", help="camera sensitivities (default Nikon 5100 (NPL))")
    g.add_argument("--illuminant", metavar="NAME", help="illuminant (default LED-B3)")
    g.add_argument("--no-colour-correction", action="store_true")
    g.add_argument("--exposure", type=float, default=1.0)
    g.add_argument("--response", choices=("srgb", "gamma", "linear"), default="srgb")
    g.add_argument("--wavelengths", default="400:700:31", metavar="START:STOP:COUNT")
    p.set_defaults(func=run)
    return p


def _free(args, default):
    if args.free is None:
        return default
    return name_list(args.free)


def _lesion_free(model, args, default):
    """With ``--lesion``: the lesion parameters of the column (its chromophores) by default."""
    if not args.lesion:
        return default
    return tuple(k for k in ("dej_melanin", "dermal_melanin", "lesion_blood") if k in model.map_aliases)


def _lesion_bounds(model, args, default):
    if not args.lesion:
        return None
    from ..inversion.lesion import lesion_bounds

    return lesion_bounds(model, _free(args, _lesion_free(model, args, default)))


def _specular(args, default):
    s = args.specular if args.specular is not None else default
    try:
        return float(s)
    except ValueError:
        return s


def run(args) -> int:
    """Run ``skinoptics fit``; returns the exit status (0 ok, 2 bad input)."""
    import torch

    from ..inversion import fit_image, fit_spectra
    from ..tissue import load_phantom

    src, out = Path(args.input), Path(args.output)
    try:
        if not src.is_file():
            raise ValidationError("input", str(src), "an existing .png or .csv file", source=_SRC)
        if out.exists() and not args.force:
            raise ValidationError("--output", str(out), "a new file (pass --force to replace it)", source=_SRC)
        if not out.parent.is_dir():
            raise ValidationError("--output", str(out), "a path in an existing folder", source=_SRC)
        model = load_phantom(args.phantom)
        if args.lesion:
            from ..inversion.lesion import lesion_column

            model = lesion_column(model, args.lesion)
        common = dict(
            method=args.solver,
            illumination=args.illumination,
            noise_sigma=args.noise_sigma,
            n_starts=args.starts,
            max_iter=args.max_iter,
            progress=args.progress,
        )
        suffix = src.suffix.lower()
        if suffix == ".png":
            if out.suffix.lower() != ".npz":
                raise ValidationError("--output", str(out), "a .npz path for a PNG input", source=_SRC)
            from ..imaging.camera import DEFAULT_ILLUMINANT, DEFAULT_SENSITIVITIES
            from ..imaging.camera.grid import parse_wavelength_grid
            from ..imaging.dermatoscope import camera_from_device
            from ..imaging.io import read_png

            img = read_png(src)
            sens = args.camera or DEFAULT_SENSITIVITIES
            light = args.illuminant or DEFAULT_ILLUMINANT
            device = dict(
                illuminant=light,
                camera=sens,
                exposure=args.exposure,
                response=args.response,
                colour_correction=not args.no_colour_correction and not sens.lower().startswith("cie"),
            )
            grid = parse_wavelength_grid(args.wavelengths, illuminant=light, sensitivities=sens, source=_SRC)
            cam = camera_from_device(device, wavelengths=grid)
            # 8-bit quantisation: σ = 1/255/√12 per value unless given
            res = fit_image(
                img,
                model,
                camera=cam,
                free=_free(args, _lesion_free(model, args, ("epidermal_melanin", "blood"))),
                bounds=_lesion_bounds(model, args, ("epidermal_melanin", "blood")),
                specular=_specular(args, "polarised"),
                tv_weight=args.tv_weight,
                **{**common, "noise_sigma": args.noise_sigma or 1.0 / 255.0 / 12**0.5},
            )
            arrays = {k: v[0].numpy() for k, v in res.params.items()}
            arrays.update({f"std_{k}": v[0].numpy() for k, v in res.std.items()})
            arrays.update({f"identifiable_{k}": v[0].numpy() for k, v in res.identifiable.items()})
            arrays["rmse"] = res.rmse[0].numpy()
            with open(out, "wb") as fh:
                np.savez(fh, **arrays)
        elif suffix == ".csv":
            if out.suffix.lower() != ".csv":
                raise ValidationError("--output", str(out), "a .csv path for a CSV input", source=_SRC)
            wl, spectra = read_spectra_csv(src)
            res = fit_spectra(
                torch.tensor(spectra),
                torch.tensor(wl),
                model,
                _free(args, _lesion_free(model, args, ("epidermal_melanin", "blood", "so2"))),
                bounds=_lesion_bounds(model, args, ("epidermal_melanin", "blood", "so2")),
                specular=_specular(args, "excluded"),
                **common,
            )
            names = list(res.names)
            with open(out, "w", newline="") as fh:
                wr = csv.writer(fh)
                wr.writerow(names + [f"std_{k}" for k in names] + [f"identifiable_{k}" for k in names] + ["rmse"])
                for i in range(spectra.shape[0]):
                    wr.writerow(
                        [f"{float(res.params[k][i]):.6g}" for k in names]
                        + [f"{float(res.std[k][i]):.4g}" for k in names]
                        + [int(bool(res.identifiable[k][i])) for k in names]
                        + [f"{float(res.rmse[i]):.4g}"]
                    )
        else:
            raise ValidationError("input", str(src), "a .png or .csv file", source=_SRC)
    except (SkinOpticsError, OSError) as exc:
        print(f"skinoptics: error: {exc}", file=sys.stderr)
        return 2
    print(
        f"fitted {res.rmse.numel()} {'pixels' if suffix == '.png' else 'spectra'} of {src.name} "
        f"({res.info['seconds_total']:.1f} s); RMSE median {float(res.rmse.median()):.4g}"
    )
    print(f"{'parameter':<26} {'median':>10} {'median std':>11} {'identifiable':>12}")
    for k, s in res.summary().items():
        print(f"{k:<26} {s['median']:>10.4g} {s['median_std']:>11.3g} {100 * s['identifiable_fraction']:>11.0f}%")
    print(f"wrote {out}")
    return 0
