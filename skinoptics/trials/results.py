"""The results of a run folder: one Parquet part per committed shard, checked before it is counted or read.

A part is written under a temporary name and renamed into place, so a crash never leaves a half-written one; but a
file can still be damaged afterwards (a disk or copy that truncates it). :func:`part_problems` opens every part's
footer and checks its schema and row count against the manifest: a damaged part is not a committed shard.
``trial status`` reports it, ``trial report`` refuses to read it, and ``trial run`` moves it to ``RUN/quarantine/``
and computes its shard again.
"""

from __future__ import annotations

import os
import re
import time
import warnings
from pathlib import Path

from ..errors import SkinOpticsError
from .manifest import MANIFEST, read_meta

__all__ = [
    "result_schema",
    "PROVENANCE_COLUMNS",
    "output_folders",
    "part_problems",
    "quarantine_parts",
    "done_shards",
    "read_results",
    "trial_status",
    "QUARANTINE",
]

QUARANTINE = "quarantine"
_PART = re.compile(r"part-(\d{5,})\.parquet")


def result_schema():
    """The columns of a result part (one row per case)."""
    import pyarrow as pa

    from .cases import METRIC_COLUMNS, STRING_COLUMNS

    return pa.schema(
        [("case_index", pa.int64()), ("case_id", pa.string()), ("status", pa.string())]
        + [(k, pa.float64()) for k in METRIC_COLUMNS]
        + [(k, pa.string()) for k in STRING_COLUMNS]
        + [("image", pa.string()), ("compute_s", pa.float64()), ("cpu_s", pa.float64()), ("worker", pa.string())]
    )


#: Result columns that depend on where/when a case ran (excluded from determinism checks).
PROVENANCE_COLUMNS = ("compute_s", "cpu_s", "worker")


def output_folders(run: Path, spec: dict) -> tuple[Path, Path]:
    """The run's parts and images folders (resolved; refused when outside the run folder)."""
    out = spec["outputs"]
    parts, images = (run / out["parts"]).resolve(), (run / out["images_dir"]).resolve()
    for p in (parts, images):
        if run not in p.parents:
            raise SkinOpticsError(f"{p}: output folder outside the run folder {run}")
    return parts, images


def _part_files(run: Path, meta: dict) -> dict[int, Path]:
    parts, _ = output_folders(run, meta["spec"])
    if not parts.is_dir():
        return {}
    found = {}
    for p in parts.iterdir():
        m = _PART.fullmatch(p.name)
        if m and int(m.group(1)) < meta["shards"]:
            found[int(m.group(1))] = p
    return found


def _shard_rows(meta: dict, shard: int) -> int:
    return min(meta["shard_size"], meta["cases"] - shard * meta["shard_size"])


def part_problems(run_dir) -> dict[int, str]:
    """Committed parts that cannot be read back whole: shard → what is wrong (empty when all are sound)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    run = Path(run_dir).resolve()
    meta = read_meta(run)
    schema, bad = result_schema(), {}
    for s, p in sorted(_part_files(run, meta).items()):
        try:
            f = pq.ParquetFile(p)
            if not f.schema_arrow.equals(schema):
                bad[s] = f"{p.name}: columns differ from the result schema"
            elif f.metadata.num_rows != _shard_rows(meta, s):
                bad[s] = f"{p.name}: {f.metadata.num_rows} rows, the manifest has {_shard_rows(meta, s)}"
        except (pa.ArrowException, OSError) as exc:
            bad[s] = f"{p.name}: unreadable ({type(exc).__name__}: {str(exc)[:120]})"
    return bad


def quarantine_parts(run_dir, problems: dict[int, str]) -> list[str]:
    """Move the damaged parts of ``problems`` to ``RUN/quarantine/`` (their shards are then not done) and warn."""
    run = Path(run_dir).resolve()
    files = _part_files(run, read_meta(run))
    folder = run / QUARANTINE
    moved = []
    for s, why in sorted(problems.items()):
        if s in files:
            folder.mkdir(exist_ok=True)
            dst = folder / f"{files[s].name}.{time.strftime('%Y%m%dT%H%M%S')}"
            os.replace(files[s], dst)
            moved.append(str(dst.relative_to(run)))
            warnings.warn(f"{run}: shard {s}: {why}; moved to {dst.relative_to(run)}, computing it again", stacklevel=2)
    return moved


def done_shards(run_dir) -> set[int]:
    """Shards whose part file exists and is sound (committed)."""
    run = Path(run_dir).resolve()
    bad = part_problems(run)
    return {s for s in _part_files(run, read_meta(run)) if s not in bad}


def _damaged(run: Path, problems) -> SkinOpticsError:
    first = next(iter(problems.values()))
    return SkinOpticsError(
        f"{run}: {len(problems)} result part(s) damaged (first: {first}); run `skinoptics trial run --run {run}` "
        "to set them aside in quarantine/ and compute their shards again"
    )


def read_results(run_dir, *, with_manifest: bool = True):
    """All committed result rows (a :class:`pyarrow.Table`), joined with the manifest's columns.

    Raises
    ------
    SkinOpticsError
        When a part is damaged (naming it; ``trial run`` recomputes it).
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    run = Path(run_dir).resolve()
    meta = read_meta(run)
    bad = part_problems(run)
    if bad:
        raise _damaged(run, bad)
    tables = []
    for s, f in sorted(_part_files(run, meta).items()):
        try:
            tables.append(pq.read_table(f, schema=result_schema()))
        except (pa.ArrowException, OSError) as exc:
            raise _damaged(run, {s: f"{f.name}: unreadable ({type(exc).__name__}: {str(exc)[:120]})"}) from exc
    table = pa.concat_tables(tables) if tables else result_schema().empty_table()
    table = table.sort_by("case_index")
    if with_manifest:
        man = pq.read_table(run / MANIFEST).drop_columns(["case_id"])
        table = table.join(man, "case_index", join_type="left outer").sort_by("case_index")
    return table


def trial_status(run_dir) -> dict:
    """Counts of a run folder: cases and shards planned/done, case errors, and damaged parts (``damaged``:
    shard → what is wrong; ``trial run`` computes them again)."""
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    run = Path(run_dir).resolve()
    meta = read_meta(run)
    bad = part_problems(run)
    files = _part_files(run, meta)
    n_done = errs = 0
    for s in sorted(set(files) - set(bad)):
        try:
            t = pq.read_table(files[s], columns=["status"])
        except (pa.ArrowException, OSError) as exc:
            bad[s] = f"{files[s].name}: unreadable ({type(exc).__name__}: {str(exc)[:120]})"
            continue
        n_done += t.num_rows
        errs += int(pc.sum(pc.not_equal(t["status"], "ok")).as_py() or 0)
    return dict(
        name=meta["name"],
        spec_hash=meta["spec_hash"],
        cases=meta["cases"],
        cases_done=n_done,
        shards=meta["shards"],
        shards_done=len(set(files) - set(bad)),
        errors=errs,
        complete=n_done == meta["cases"],
        damaged={int(s): why for s, why in sorted(bad.items())},
    )
