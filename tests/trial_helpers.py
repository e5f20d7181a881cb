"""Small trial specs and comparisons shared by the trial tests (tests/test_trials*.py)."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

TINY = """
[trial]
name = "tiny"
seed = 7
design = "paired"

[population]
sampling = "sobol"
patients = {patients}
mix = {{ "fitzpatrick-ii" = 1, "fitzpatrick-v" = 1 }}

[population.jitter]
epidermal_melanin = [0.8, 1.25]

[population.lesions.junctional]
library = "junctional-nevus-light"
shape = "disk"
depth_mm = [0.02, 0.08]
radius_mm = [1.5, 2.0]

[population.lesions.dermal]
library = "dermal-nevus"
shape = "irregular"
depth_mm = [0.15, 0.25]
radius_mm = [1.5, 2.0]
irregularity = [0.1, 0.3]

[imaging]
pixels = {pixels}
wavelengths_nm = [400, 700, {wavelengths}]

[[devices]]
name = "polarised"
polarised = true
noise = {{ full_well_electrons = 5000, read_noise_electrons = 5 }}

[[devices]]
name = "raw"
polarised = false
colour_correction = false
blur_sigma_mm = 0.1

[outputs]
shard_size = 2
contact_sheet = 4
bootstrap = 200
"""


def tiny_text(patients: int = 4, pixels: int = 16, wavelengths: int = 8) -> str:
    return TINY.format(patients=patients, pixels=pixels, wavelengths=wavelengths)


def write_spec(folder: Path, text: str, name: str = "spec.toml") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    p = folder / name
    p.write_text(text)
    return p


def tiny_raw(**kw) -> dict:
    return copy.deepcopy(tomllib.loads(tiny_text(**kw)))


def deterministic(table):
    """The result columns that must not depend on the engine (drops where/when a case ran)."""
    from skinoptics.trials.engine import PROVENANCE_COLUMNS

    return table.drop_columns(list(PROVENANCE_COLUMNS))
