"""CRB vs the empirical spread of the image inversion (issue 23): ``python fitting/design_crb_check.py``.

For each Fitzpatrick phantom, a uniform skin patch imaged 400 times by the demo trial's device A (LED-B3, Nikon
D5100 + ColorChecker correction, 20000 e⁻ full well, 5 e⁻ read noise, no blur) is inverted pixel by pixel
(:func:`skinoptics.inversion.fit_image`, km-calibrated); the std of the estimates is compared with the Cramér-Rao
bound of the image model (:func:`skinoptics.design.checks.crb_vs_inversion`). Writes docs/design/crb_check.json.
"""

import json
import sys
import warnings
from pathlib import Path

from skinoptics.design.checks import CHECK_PARAMETERS, crb_vs_inversion
from skinoptics.tissue import load_phantom

OUT = Path(__file__).resolve().parents[1] / "docs" / "design" / "crb_check.json"


def main() -> int:
    rows = {}
    for i, ph in enumerate(["fitzpatrick-i", "fitzpatrick-iii", "fitzpatrick-v", "fitzpatrick-vi"]):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # the fit's own std assumes a noise level; unused here
            rows[ph] = crb_vs_inversion(load_phantom(ph), pixels=20, seed=100 + i)
    OUT.write_text(json.dumps(rows, indent=1))
    print("| phantom | " + " | ".join(f"{k} CRB / empirical (ratio)" for k in CHECK_PARAMETERS) + " |")
    print("|---|---|---|---|")
    for ph, r in rows.items():
        cells = [f"{r['crb'][k]:.3g} / {r['empirical_std'][k]:.3g} ({r['ratio'][k]:.2f})" for k in CHECK_PARAMETERS]
        print(f"| {ph} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
