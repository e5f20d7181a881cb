"""The trial manifest: every case (patient × device) with its seed and resolved parameters, written before any runs.

``plan`` writes ``RUN/manifest.parquet`` (one row per case; one Parquet row group per shard, so a driver reads one
shard at a time and millions of cases never sit in memory), ``RUN/spec.toml`` (the spec as given) and
``RUN/trial.json`` (spec hash, counts, versions). Per-case seeds are BLAKE2b hashes of (trial seed, case id), so the
same spec gives bit-identical manifests on any machine and any engine; nothing depends on the wall clock.
"""

from __future__ import annotations

import json
import platform
from contextlib import nullcontext
from pathlib import Path

from ..errors import SkinOpticsError
from ..outputs import check_replaceable, is_owned
from .files import run_lock, staged_trial_folder
from .population import derive_seed, sample_trial_patients
from .spec import TrialSpec

__all__ = ["plan_trial", "manifest_schema", "software_versions", "read_meta", "MANIFEST", "META"]

MANIFEST = "manifest.parquet"
META = "trial.json"
SPEC_COPY = "spec.toml"


def software_versions() -> dict:
    """Versions recorded in the manifest (the numbers a case's result depends on)."""
    import colour
    import numpy
    import pyarrow
    import skimage
    import torch

    from .. import __version__

    return dict(
        skinoptics=__version__,
        torch=torch.__version__,
        numpy=numpy.__version__,
        colour_science=colour.__version__,
        scikit_image=skimage.__version__,
        pyarrow=pyarrow.__version__,
        python=platform.python_version(),
    )


def manifest_schema():
    import pyarrow as pa

    f64, i64, s = pa.float64(), pa.int64(), pa.string()
    return pa.schema(
        [
            ("case_index", i64),
            ("case_id", s),
            ("shard", i64),
            ("patient_index", i64),
            ("patient_id", s),
            ("device", s),
            ("seed", i64),
            ("skin_type", s),
            ("phantom", s),
            ("lesion_type", s),
            ("lesion_library", s),
            ("lesion_shape", s),
            ("lesion_depth_mm", f64),
            ("lesion_radius_mm", f64),
            ("lesion_melanin_scale", f64),
            ("lesion_aspect", f64),
            ("lesion_angle_deg", f64),
            ("lesion_irregularity", f64),
            ("lesion_shape_seed", i64),
            ("overrides_json", s),
            ("jitter_json", s),
            ("device_json", s),
            ("spec_hash", s),
            ("versions_json", s),
        ]
    )


def _cases(spec: TrialSpec):
    """Yield manifest rows in case order (patient-major; devices inner, so a shard holds whole patients)."""
    pop = spec.population
    seed = spec.seed
    patients = sample_trial_patients(pop, pop["patients"], derive_seed(seed, "population"))
    devices = spec.devices
    versions = json.dumps(software_versions(), sort_keys=True)
    paired = spec.data["trial"]["design"] == "paired"
    shard_size = spec.data["outputs"]["shard_size"]
    k = 0
    for p in patients:
        devs = devices if paired else [devices[p["patient_index"] % len(devices)]]
        for d in devs:
            case_id = f"{p['patient_id']}-{d['name']}"
            yield dict(
                case_index=k,
                case_id=case_id,
                shard=k // shard_size,
                patient_index=p["patient_index"],
                patient_id=p["patient_id"],
                device=d["name"],
                seed=derive_seed(seed, "case", case_id),
                skin_type=p["skin_type"],
                phantom=p["phantom"],
                lesion_type=p["lesion_type"],
                lesion_library=p["lesion_library"],
                lesion_shape=p["lesion_shape"],
                lesion_depth_mm=p["lesion_depth_mm"],
                lesion_radius_mm=p["lesion_radius_mm"],
                lesion_melanin_scale=p["lesion_melanin_scale"],
                lesion_aspect=p["lesion_aspect"],
                lesion_angle_deg=p["lesion_angle_deg"],
                lesion_irregularity=p["lesion_irregularity"],
                lesion_shape_seed=p["lesion_shape_seed"],
                overrides_json=json.dumps(p["overrides"], sort_keys=True),
                jitter_json=json.dumps(p["jitter"], sort_keys=True),
                device_json=json.dumps(d, sort_keys=True),
                spec_hash=spec.hash,
                versions_json=versions,
            )
            k += 1


def read_meta(run_dir) -> dict:
    p = Path(run_dir) / META
    if not p.is_file():
        raise SkinOpticsError(f"{run_dir}: not a trial run folder (no {META}; run `skinoptics trial plan` first)")
    return json.loads(p.read_text())


def plan_trial(spec: TrialSpec, run_dir, *, force: bool = False) -> dict:
    """Write the manifest of ``spec`` into ``run_dir`` (atomic: a temporary folder beside it, then renamed).

    An existing run folder with the same spec hash is kept as it is (its results stay valid; ``run`` resumes);
    one with another spec is refused unless ``force``, which replaces it. A folder is only ever replaced when
    skinoptics created it (it holds the :data:`skinoptics.outputs.MARKER` file that ``plan`` writes) or is empty:
    a non-empty folder of anything else is refused whatever ``force`` says, and nothing in it is touched.

    Returns
    -------
    dict
        The run's metadata (``trial.json``).

    Raises
    ------
    SkinOpticsError
        The folder holds a run of another spec (and not ``force``), or is not a skinoptics run folder and not empty.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    run = Path(run_dir).resolve()
    if (run / META).is_file():
        meta = read_meta(run)
        if meta["spec_hash"] == spec.hash and not force:
            return meta
        if not force:
            hint = (
                f"replace it with `skinoptics trial plan SPEC --run {run_dir} --force`"
                if is_owned(run)
                else "it was not created by this version of skinoptics, so it is never replaced: remove it yourself"
            )
            raise SkinOpticsError(
                f"{run}: holds a run of another spec (hash {meta['spec_hash'][:12]} ≠ {spec.hash[:12]}); choose "
                f"another run folder, or {hint}"
            )
    check_replaceable(run, what="trial run folder")
    run.parent.mkdir(parents=True, exist_ok=True)
    # a run folder being replaced is locked first, so `plan --force` never moves a folder from under a running driver
    locked = run_lock(run) if (run / META).is_file() and is_owned(run) else nullcontext()
    with locked, staged_trial_folder(run, prefix=f".{run.name}.plan-", kind="trial-run") as tmp:
        schema = manifest_schema()
        shard_size = spec.data["outputs"]["shard_size"]
        n = 0
        with pq.ParquetWriter(tmp / MANIFEST, schema, compression="zstd") as w:
            batch = []
            for row in _cases(spec):
                batch.append(row)
                if len(batch) == shard_size:
                    w.write_table(pa.Table.from_pylist(batch, schema=schema), row_group_size=shard_size)
                    n += len(batch)
                    batch = []
            if batch:
                w.write_table(pa.Table.from_pylist(batch, schema=schema), row_group_size=shard_size)
                n += len(batch)
        meta = dict(
            name=spec.name,
            spec_hash=spec.hash,
            source=spec.source,
            cases=n,
            patients=spec.population["patients"],
            devices=[d["name"] for d in spec.devices],
            shards=-(-n // shard_size),
            shard_size=shard_size,
            seed=spec.seed,
            versions=software_versions(),
            spec=spec.data,
        )
        (tmp / SPEC_COPY).write_text(spec.text, encoding="utf-8")
        (tmp / META).write_text(json.dumps(meta, indent=1, sort_keys=True))
    return meta
