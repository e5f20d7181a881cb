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


CLI = "import sys; from skinoptics.cli import main; sys.exit(main(sys.argv[1:]))"


def start_cli(*args: str, **popen):
    """Start ``skinoptics ARGS…`` as a subprocess (one torch thread; stdout dropped, stderr piped)."""
    import os
    import subprocess
    import sys

    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    popen = dict(dict(stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env), **popen)
    return subprocess.Popen([sys.executable, "-c", CLI, "--threads", "1", *map(str, args)], **popen)


def wait_for(predicate, timeout: float = 60.0, proc=None, step: float = 0.01) -> bool:
    """Poll ``predicate()`` until true (True), ``timeout`` seconds pass or ``proc`` exits (False)."""
    import time

    deadline = time.time() + timeout
    while time.time() < deadline:
        if predicate():
            return True
        if proc is not None and proc.poll() is not None:
            return bool(predicate())
        time.sleep(step)
    return False


def alive(pids) -> list[int]:
    """The processes of ``pids`` still running (a zombie, dead but not yet reaped, counts as gone)."""
    import psutil

    out = []
    for pid in pids:
        try:
            if psutil.Process(pid).status() != psutil.STATUS_ZOMBIE:
                out.append(pid)
        except psutil.NoSuchProcess:
            pass
    return out
