"""The distributed engine on one machine: a local Dask cluster (127.0.0.1, 2 workers × 1 thread).

A worker is SIGKILLed mid-run; the trial still ends with exactly N unique rows, bit-identical to a serial run. A
TLS cluster (temporary certificates) checks the remote-scheduler path with ``distributed.security.Security``.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("pyarrow")
distributed = pytest.importorskip("distributed")

from skinoptics.trials import load_spec, plan_trial, read_results, run_trial  # noqa: E402
from skinoptics.trials.engine import make_executor  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from trial_helpers import deterministic, tiny_text, write_spec  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_thread")


def _host(address: str) -> str:
    return address.split("://", 1)[1].rsplit(":", 1)[0]


@pytest.fixture(scope="module")
def serial_ref(tmp_path_factory):
    root = tmp_path_factory.mktemp("serial")
    plan_trial(load_spec(write_spec(root, tiny_text(patients=6))), root / "run")
    run_trial(root / "run", engine="serial", progress=False)
    return deterministic(read_results(root / "run"))


def test_local_tls_cluster_on_localhost_survives_a_killed_worker(tmp_path, serial_ref):
    """One local cluster (TLS with temporary certificates when `cryptography` is there), bound to 127.0.0.1; the
    driver connects to its address with a Security object, as to a remote scheduler; a worker is SIGKILLed after
    the first shard lands."""
    psutil = pytest.importorskip("psutil")
    try:
        import cryptography  # noqa: F401
        from distributed.security import Security

        sec, scheme = Security.temporary(), "tls"
    except ImportError:
        sec, scheme = None, "tcp"
    plan_trial(load_spec(write_spec(tmp_path, tiny_text(patients=6))), tmp_path / "run")
    ex0, close0 = make_executor("dask", 2, security=sec)
    killed = []
    try:
        local = ex0.client
        local.wait_for_workers(2, timeout=60)
        addr = local.scheduler.address
        assert addr.startswith(f"{scheme}://127.0.0.1:")
        info = local.scheduler_info()
        assert all(_host(a) == "127.0.0.1" for a in info["workers"])
        assert all(w["nthreads"] == 1 for w in info["workers"].values())
        pids = list(local.run(os.getpid).values())
        for proc in [psutil.Process()] + [psutil.Process(p) for p in pids]:  # scheduler (here) and the workers
            listening = [c.laddr.ip for c in proc.net_connections() if c.status == psutil.CONN_LISTEN]
            assert listening and set(listening) == {"127.0.0.1"}, (proc.pid, listening)

        def killer():
            for _ in range(3000):
                if any((tmp_path / "run/parts").glob("part-*.parquet")):
                    os.kill(pids[0], signal.SIGKILL)
                    killed.append(pids[0])
                    return
                time.sleep(0.005)

        ex, close = make_executor("dask", address=addr, security=sec)  # the remote-scheduler path
        t = threading.Thread(target=killer)
        t.start()
        try:
            rec = run_trial(tmp_path / "run", engine="dask", workers=2, executor=ex, progress=False)
        finally:
            t.join()
            close()
    finally:
        close0()
    assert killed
    assert rec["cases_done"] == 12
    got = deterministic(read_results(tmp_path / "run"))
    assert got.num_rows == 12 and len(set(got["case_id"].to_pylist())) == 12
    assert got.equals(serial_ref)
