"""Running a planned trial: shards of cases on a :class:`concurrent.futures.Executor`, atomic parts, resume.

Engines (all behind the one ``Executor`` interface; no scheduler of our own):

- ``process`` (default): :class:`concurrent.futures.ProcessPoolExecutor` (forkserver), one torch thread per worker;
- ``dask``: a ``distributed`` client's executor (``pip install skinoptics[dask]``): a local cluster bound to
  127.0.0.1 (``workers`` processes × 1 thread, forked from a preloaded forkserver; its HTTP/dashboard port on
  127.0.0.1 too), or a remote scheduler (``address="tcp://…"`` or ``"tls://…"`` with a
  :class:`distributed.security.Security`); Dask ``resources`` (e.g. ``{"GPU": 1}``) pin shards to GPU workers.
  On Slurm/PBS start the cluster with dask-jobqueue and pass its scheduler address;
- ``serial``: in this process (reference runs and tests).

A shard is a contiguous block of cases (one manifest row group). A worker renders the shard's cases, writes their
images into ``images/.tmp-…`` and the rows into ``parts/.tmp-…``, then renames both into place
(``images/shard-NNNNN/``, ``parts/part-NNNNN.parquet``). The part file is the shard's commit marker: ``run`` again
(after a crash, a killed worker or a killed driver) skips every shard whose part exists and redoes the others, so no
case is lost and none appears twice. A shard run twice (a worker lost after writing) writes the same bytes again.
A case that raises gets ``status = "error: …"`` and NaN metrics; the shard still completes. At most
``max_in_flight`` shards (default 2 × workers) are submitted at once.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import socket
import time
import uuid
from concurrent.futures import FIRST_COMPLETED, Executor, Future, wait
from pathlib import Path

from ..errors import SkinOpticsError, ValidationError
from .files import run_lock
from .lifeline import DRIVER_ENV, die_with_parent, sigterm_raises
from .manifest import MANIFEST, read_meta, software_versions
from .results import (
    PROVENANCE_COLUMNS,
    done_shards,
    output_folders,
    part_problems,
    quarantine_parts,
    read_results,
    result_schema,
    trial_status,
)

__all__ = [
    "run_trial",
    "trial_status",
    "run_shard",
    "make_executor",
    "InlineExecutor",
    "result_schema",
    "quiet_dask_config",
    "output_folders",
    "PROVENANCE_COLUMNS",
    "read_results",
    "done_shards",
    "ENGINES",
    "MAX_WORKERS",
    "check_count",
]

ENGINES = ("process", "dask", "serial")
#: Most worker processes one driver starts (each holds a few hundred MB).
MAX_WORKERS = 256
RUNS_LOG = "runs.jsonl"
#: Modules a process-pool worker needs, imported once in the forkserver (colour-science alone takes seconds).
WORKER_PRELOAD = [
    "skinoptics.trials.lifeline",  # first: the forkserver dies with the driver (see lifeline.py)
    "torch",
    "colour",
    "skimage.color",
    "skimage.io",
    "pyarrow.parquet",
    "skinoptics.imaging.dermatoscope",
    "skinoptics.imaging.reader",
    "skinoptics.imaging.colour",
    "skinoptics.trials.cases",
    "skinoptics.trials.engine",
]


def start_forkserver(ctx, preload) -> None:
    """Start multiprocessing's forkserver with ``preload`` imported, resolving ``skinoptics`` as this process does.

    Python's forkserver (3.11–3.12) imports its preload modules with the *current directory* first on ``sys.path``
    and ignores the parent's path. Run from a source checkout with a non-editable install, the workers would then
    import the checkout's ``skinoptics/`` (which lacks the ``skinoptics.models`` data) instead of the installed
    package. The server is started here with this process's package location first and the current directory
    left out (``PYTHONSAFEPATH``); the environment is restored afterwards.
    """
    import multiprocessing.forkserver as fs

    import skinoptics

    root = str(Path(skinoptics.__file__).resolve().parents[1])
    saved = {k: os.environ.get(k) for k in ("PYTHONPATH", "PYTHONSAFEPATH", DRIVER_ENV)}
    rest = [p for p in (saved["PYTHONPATH"] or "").split(os.pathsep) if p and p != root]
    os.environ["PYTHONPATH"] = os.pathsep.join([root, *rest])
    os.environ["PYTHONSAFEPATH"] = "1"
    os.environ[DRIVER_ENV] = str(os.getpid())  # the server dies with this process (lifeline.py)
    try:
        ctx.set_forkserver_preload(list(preload))
        fs.ensure_running()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class InlineExecutor(Executor):
    """Runs each call at submit time in this process (the ``serial`` engine)."""

    def submit(self, fn, /, *args, **kwargs):
        """Run ``fn(*args, **kwargs)`` now, in this process, and return its finished ``Future``."""
        f = Future()
        try:
            f.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # noqa: BLE001 - delivered through the future, as any executor does
            f.set_exception(exc)
        return f


def init_worker(driver_pid: int | None = None) -> None:
    """One torch (and BLAS/OpenMP) thread per worker process; with ``driver_pid``, die with the driver."""
    if driver_pid is not None:
        die_with_parent(driver_pid)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MKL_NUM_THREADS", "1")
    import torch

    if torch.get_num_threads() != 1:
        torch.set_num_threads(1)


def _write_png(path: Path, image) -> None:
    import numpy as np
    from skimage.io import imsave

    imsave(path, (np.clip(image, 0, 1) * 255 + 0.5).astype(np.uint8), check_contrast=False)


def run_shard(run_dir: str, shard: int) -> dict:
    """Render one shard of a planned run and commit it atomically (the task every engine runs).

    Returns
    -------
    dict
        ``shard``, ``cases``, ``errors``, ``compute_s`` (sum over cases of render + reader time [s]),
        ``cpu_s`` (the worker's CPU time in the cases [s]), ``wall_s`` (the whole task, reading and writing
        included [s]) and ``worker``.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    from .cases import METRIC_COLUMNS, STRING_COLUMNS, empty_metrics, render_case

    t_start = time.perf_counter()
    init_worker()
    run = Path(run_dir).resolve()
    meta = read_meta(run)
    spec = meta["spec"]
    parts, images = output_folders(run, spec)
    rows = pq.ParquetFile(run / MANIFEST).read_row_group(shard).to_pylist()
    ctx = dict(
        imaging_json=json.dumps(spec["imaging"], sort_keys=True),
        reference_json=json.dumps(spec["reference"], sort_keys=True),
        metrics=spec["metrics"],
    )
    save = spec["outputs"]["images"] == "png"
    tag = uuid.uuid4().hex[:8]
    tmp_img = images / f".tmp-shard-{shard:05d}-{tag}"
    final_img = images / f"shard-{shard:05d}"
    worker = f"{socket.gethostname()}:{os.getpid()}"
    out_rows, compute, cpu, errors = [], 0.0, 0.0, 0
    tmp_part = parts / f".tmp-part-{shard:05d}-{tag}.parquet"
    try:
        if save:
            tmp_img.mkdir(parents=True, exist_ok=True)
        for case in rows:
            case = dict(case, overrides=json.loads(case["overrides_json"]))
            t0, c0 = time.perf_counter(), time.process_time()
            try:
                metrics, image, ref = render_case(case, ctx)
                status = "ok"
            except Exception as exc:  # noqa: BLE001 - a per-case error is data, never a dead shard
                metrics, image, ref = {}, None, None
                status = f"error: {type(exc).__name__}: {str(exc)[:300]}"
                errors += 1
            dt, dc = time.perf_counter() - t0, time.process_time() - c0
            compute += dt
            cpu += dc
            rel = ""
            if save and image is not None:
                _write_png(tmp_img / f"{case['case_id']}.png", image)
                rel = f"{spec['outputs']['images_dir']}/shard-{shard:05d}/{case['case_id']}.png"
                if ref is not None and not (tmp_img / f"reference-{case['patient_id']}.png").exists():
                    _write_png(tmp_img / f"reference-{case['patient_id']}.png", ref)
            full = dict(empty_metrics(), **metrics)
            out_rows.append(
                dict(
                    case_index=case["case_index"],
                    case_id=case["case_id"],
                    status=status,
                    **{k: float(full[k]) for k in METRIC_COLUMNS},
                    **{k: str(full[k]) for k in STRING_COLUMNS},
                    image=rel,
                    compute_s=dt,
                    cpu_s=dc,
                    worker=worker,
                )
            )
        parts.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pylist(out_rows, schema=result_schema()), tmp_part, compression="zstd")
        if save:
            if final_img.exists():  # a previous attempt got this far, then died before its part: same content
                shutil.rmtree(final_img, ignore_errors=True)
            os.replace(tmp_img, final_img)
        os.replace(tmp_part, parts / f"part-{shard:05d}.parquet")  # the commit
    except BaseException:  # a full disk, a failed write: leave no temporary behind (the shard is redone)
        shutil.rmtree(tmp_img, ignore_errors=True)
        tmp_part.unlink(missing_ok=True)
        raise
    return dict(
        shard=shard,
        cases=len(rows),
        errors=errors,
        compute_s=compute,
        cpu_s=cpu,
        wall_s=time.perf_counter() - t_start,
        worker=worker,
    )


def make_executor(
    engine: str = "process",
    workers: int = 2,
    *,
    address: str | None = None,
    security=None,
    resources: dict | None = None,
):
    """An executor for ``engine`` and a function that shuts it (and any local cluster) down.

    Parameters
    ----------
    engine : {"process", "dask", "serial"}
    workers : int
        Worker processes (process pool; local Dask cluster: processes × 1 thread).
    address : str, optional
        Dask scheduler address (``tcp://host:8786`` or ``tls://…``); default: a local cluster on 127.0.0.1.
    security : distributed.security.Security, optional
        TLS settings for a remote scheduler.
    resources : dict, optional
        Dask resources each shard needs (e.g. ``{"GPU": 1}``).
    """
    if engine == "serial":
        init_worker()
        return InlineExecutor(), lambda abort=False: None
    if engine == "process":
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        # forkserver: a clean server process (no torch thread pools inherited, unlike fork) that imports torch and
        # the case code once; workers fork from it, so starting (or rebuilding after a lost worker) is cheap.
        ctx = mp.get_context("forkserver")
        start_forkserver(ctx, WORKER_PRELOAD)
        ex = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=init_worker, initargs=(os.getpid(),))

        def close(abort: bool = False):
            if abort:  # interrupted or terminated: do not wait for the shards in progress
                if hasattr(ex, "kill_workers"):  # Python ≥ 3.14
                    ex.kill_workers()
                else:
                    for proc in list((getattr(ex, "_processes", None) or {}).values()):
                        proc.kill()
            ex.shutdown(wait=not abort, cancel_futures=True)

        return ex, close
    if engine == "dask":
        try:
            from distributed import Client, LocalCluster
        except ImportError as exc:
            raise SkinOpticsError("the dask engine needs the [dask] extra: pip install 'skinoptics[dask]'") from exc
        cluster = None
        if address:
            client = Client(address, security=security, set_as_default=False)
        else:
            import dask

            os.environ.setdefault("OMP_NUM_THREADS", "1")
            # the statistical profiler wakes every 10 ms and takes the GIL: on a busy box it slows the cases
            # and Dask's low MALLOC_TRIM_THRESHOLD_ (64 KiB) returns every freed image buffer to the OS
            environ = {
                k: v
                for k, v in dask.config.get("distributed.nanny.pre-spawn-environ").items()
                if k != "MALLOC_TRIM_THRESHOLD_"
            }
            cfg = dict(quiet_dask_config(environ), **{"distributed.worker.multiprocessing-method": "forkserver"})
            with dask.config.set(cfg):
                from distributed.utils import get_mp_context

                # workers fork from one forkserver that has imported torch, colour-science and the case code once
                # (as the process pool does) instead of each spawning and importing them itself
                start_forkserver(get_mp_context(), ["distributed", *WORKER_PRELOAD])
                cluster = LocalCluster(
                    n_workers=workers,
                    threads_per_worker=1,
                    processes=True,
                    host="127.0.0.1",
                    dashboard_address="127.0.0.1:0",
                    silence_logs=40,
                    security=security,
                    preload=WORKER_PRELOAD,
                )  # imports before the first shard, as the pool
            client = Client(cluster, set_as_default=False)
        ex = client.get_executor(pure=False, **({"resources": resources} if resources else {}))

        def close(abort: bool = False):
            client.close()
            if cluster is not None:
                cluster.close()

        ex.client, ex.cluster = client, cluster
        return ex, close
    raise SkinOpticsError(f"engine {engine!r}: expected one of {', '.join(ENGINES)}")


def quiet_dask_config(environ: dict | None = None) -> dict:
    """Dask settings for CPU-bound, GIL-holding shards on a few cores (pass them to your own cluster too).

    A Dask worker's event loop wakes up every 20 ms (tick), 100 ms (memory monitor), 500 ms (system monitor) and
    10 ms (statistical profiler); each wake-up takes the GIL from the case being rendered, which costs little on an
    idle core and a lot on an oversubscribed one. These settings wake it every second and switch the profiler off.
    """
    cfg = {
        "distributed.worker.profile.enabled": False,
        "distributed.admin.tick.interval": "1s",
        "distributed.admin.system-monitor.interval": "1s",
        "distributed.worker.memory.monitor-interval": "1s",
    }
    if environ is not None:
        cfg["distributed.nanny.pre-spawn-environ"] = environ
    return cfg


def _clean_temporaries(run: Path, spec: dict) -> None:
    for folder in output_folders(run, spec):
        if folder.is_dir():
            for p in folder.glob(".tmp-*"):
                shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)


def run_trial(
    run_dir,
    *,
    engine: str = "process",
    workers: int = 2,
    address: str | None = None,
    security=None,
    resources: dict | None = None,
    max_in_flight: int | None = None,
    max_retries: int = 3,
    progress: bool = True,
    executor: Executor | None = None,
    limit_shards: int | None = None,
) -> dict:
    """Run (or resume) a planned trial.

    Parameters
    ----------
    run_dir : path
        A folder written by :func:`skinoptics.trials.plan_trial`.
    engine, workers, address, security, resources
        See :func:`make_executor`.
    max_in_flight : int, optional
        Shards submitted at once (default 2 × workers).
    max_retries : int
        Times a shard is resubmitted after its task failed (a lost worker, a broken pool).
    executor : Executor, optional
        Use this executor instead of making one (it is not shut down).
    limit_shards : int, optional
        Stop after this many shards (a partial run; ``run`` again resumes).

    Returns
    -------
    dict
        ``cases_done``, ``cases_run``, ``errors``, ``failed_shards``, ``wall_s``, ``compute_s``,
        ``overhead_per_case_s`` and ``overhead_fraction`` (engine time per case over compute time per case).
    """
    check_count("workers", workers, MAX_WORKERS)
    for name, v in (("max_in_flight", max_in_flight), ("limit_shards", limit_shards)):
        if v is not None:
            check_count(name, v, 10**9, lo=1 if name == "max_in_flight" else 0)
    run = Path(run_dir).resolve()
    meta = read_meta(run)
    with run_lock(run), sigterm_raises():  # one driver per folder; SIGTERM cleans up as Ctrl-C does
        return _drive(
            run,
            meta,
            engine=engine,
            workers=workers,
            address=address,
            security=security,
            resources=resources,
            cap=max_in_flight,
            max_retries=max_retries,
            progress=progress,
            executor=executor,
            limit_shards=limit_shards,
        )


def check_count(name: str, value, hi: int, *, lo: int = 1, source: str = "run_trial") -> int:
    """``value`` as an int in [lo, hi], else a :class:`ValidationError` naming ``name`` and the range."""
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ValidationError(name, value, f"an integer in [{lo}, {hi}]", source=source)
    return value


def _drive(
    run, meta, *, engine, workers, address, security, resources, cap, max_retries, progress, executor, limit_shards
):
    """The body of :func:`run_trial`, under the run lock."""
    from concurrent.futures.process import BrokenProcessPool

    from tqdm.auto import tqdm

    spec = meta["spec"]
    now = software_versions()
    if meta["versions"] != now:
        import warnings

        warnings.warn(f"{run}: planned with {meta['versions']}, running with {now}", stacklevel=2)
    _clean_temporaries(run, spec)
    quarantined = quarantine_parts(run, part_problems(run))  # damaged parts are set aside and recomputed
    done = done_shards(run)
    shard_size = meta["shard_size"]
    sizes = {s: min(shard_size, meta["cases"] - s * shard_size) for s in range(meta["shards"])}
    todo = [s for s in range(meta["shards"]) if s not in done]
    if limit_shards is not None:
        todo = todo[:limit_shards]
    t0 = time.perf_counter()
    own = executor is None
    if own and todo:
        executor, close = make_executor(engine, workers, address=address, security=security, resources=resources)
    else:
        close = lambda abort=False: None  # noqa: E731
    n_workers = workers if engine != "serial" else 1
    cap = cap or 2 * n_workers
    bar = tqdm(
        total=meta["cases"],
        initial=sum(sizes[s] for s in done),
        unit="case",
        desc=meta["name"],
        disable=not progress,
        smoothing=0.05,
    )
    pending, in_flight, tries, failed = list(reversed(todo)), {}, {}, []
    cases_run = errors = 0
    compute = task = cpu = 0.0
    first_shard_s = cases_first = None
    try:
        while pending or in_flight:
            while pending and len(in_flight) < cap:
                s = pending.pop()
                in_flight[executor.submit(run_shard, str(run), s)] = s
            finished, _ = wait(list(in_flight), return_when=FIRST_COMPLETED)
            broken = False
            for f in finished:
                s = in_flight.pop(f)
                try:
                    r = f.result()
                except BrokenProcessPool:
                    broken = True
                    pending.append(s)
                    tries[s] = tries.get(s, 0) + 1
                    continue
                except Exception as exc:  # noqa: BLE001 - a lost worker/task: resubmit, then give up on the shard
                    tries[s] = tries.get(s, 0) + 1
                    if tries[s] <= max_retries:
                        pending.append(s)
                    else:
                        failed.append((s, f"{type(exc).__name__}: {exc}"))
                    continue
                cases_run += r["cases"]
                errors += r["errors"]
                compute += r["compute_s"]
                task += r["wall_s"]
                cpu += r["cpu_s"]
                if first_shard_s is None:
                    first_shard_s, cases_first = time.perf_counter() - t0, r["cases"]
                bar.update(r["cases"])
            if broken and own and engine == "process":
                # A worker process died: the pool is unusable. Every in-flight shard is requeued on a new pool.
                pending.extend(in_flight.values())
                in_flight.clear()
                if any(t > max_retries for t in tries.values()):
                    raise SkinOpticsError(f"{run}: the process pool broke {max(tries.values())} times; giving up")
                close()
                committed = done_shards(run)  # a shard that finished before the pool broke is not redone
                for s in [s for s in pending if s in committed]:
                    pending.remove(s)
                    bar.update(sizes[s])
                executor, close = make_executor(engine, workers)
    except BaseException:  # interrupted, terminated or given up: kill the workers, do not wait for their shards
        bar.close()
        close(abort=True)
        raise
    bar.close()
    close()
    wall = time.perf_counter() - t0
    if not failed:
        _clean_temporaries(run, spec)  # left by a worker killed mid-shard (its shard was redone)
    per_case = (wall * n_workers - compute) / cases_run if cases_run else math.nan
    compute_case = compute / cases_run if cases_run else math.nan
    rec = dict(
        engine=engine,
        workers=n_workers,
        address=address,
        cases_run=cases_run,
        errors=errors,
        wall_s=wall,
        compute_s=compute,
        cpu_s=cpu,
        overhead_per_case_s=per_case,
        overhead_fraction=per_case / compute_case if cases_run else math.nan,
        task_s=task,
        task_overhead_fraction=(task - compute) / compute if compute else math.nan,
        first_shard_s=first_shard_s,
        cases_after_first=cases_run - (cases_first or 0),
        failed_shards=failed,
        quarantined=quarantined,
        load_avg=os.getloadavg(),
        time=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    )
    try:
        with open(run / RUNS_LOG, "a") as fh:
            fh.write(json.dumps(rec) + "\n")
    except OSError as exc:  # e.g. a full disk: the results are committed, only the log line is lost
        import warnings

        warnings.warn(f"{run / RUNS_LOG}: run not logged ({exc})", stacklevel=2)
    status = trial_status(run)
    rec.update(cases_done=status["cases_done"], cases=status["cases"])
    if failed:
        raise SkinOpticsError(
            f"{run}: {len(failed)} shard(s) failed after {max_retries} retries "
            f"(first: shard {failed[0][0]}: {failed[0][1]}); run again to resume"
        )
    return rec
