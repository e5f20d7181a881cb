"""Round trip of the lesion chromophore parameters on rendered library lesions (issue 23):
``python fitting/design_lesion_round_trip.py``.

Four library lesion types composed into fitzpatrick-iii under a 2.5 mm disk (structure profiles at 1), rendered by
the Dermatoscope (km-calibrated, lateral transport on), then inverted at the lesion core by
:func:`skinoptics.design.checks.lesion_round_trip`: (a) the 31-band diffuse reflectance, every lesion parameter
free; (b) the noisy RGB image of device A (no blur), 64 pixels fitted one by one, chromophores free. Writes
docs/design/lesion_round_trip.json and prints a Markdown table of relative errors.
"""

import json
import sys
import warnings
from pathlib import Path

from skinoptics.design.checks import lesion_round_trip
from skinoptics.tissue import load_phantom

OUT = Path(__file__).resolve().parents[1] / "docs" / "design" / "lesion_round_trip.json"
TYPES = ("junctional-nevus-light", "compound-nevus", "blue-nevus", "dermal-nevus")


def main() -> int:
    host = load_phantom("fitzpatrick-iii")
    rows = {}
    for lt in TYPES:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            rows[lt] = dict(spectra=lesion_round_trip(host, lt), rgb=lesion_round_trip(host, lt, rgb=True, seed=0))
    OUT.write_text(json.dumps(rows, indent=1))
    print("| lesion | data | " + " | ".join(("dej_melanin", "dermal_melanin", "lesion_blood")) + " |")
    print("|---|---|---|---|---|")
    for lt, r in rows.items():
        for kind, v in r.items():
            cells = [
                f"{100 * v['relative_error'][k]:+.1f} %" if k in v["relative_error"] else "–"
                for k in ("dej_melanin", "dermal_melanin", "lesion_blood")
            ]
            print(f"| {lt} | {kind} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
