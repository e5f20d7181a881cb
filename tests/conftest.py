"""Shared test fixtures.

``shared_dir`` points at ../shared beside the repository (the project's data room). Users' clones do not have it,
so tests that need it skip with a reason instead of failing.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    """Path of ../shared; skips the test when it is absent."""
    if not (SHARED / "data").is_dir():
        pytest.skip(f"../shared/data not found next to the repository ({SHARED}); it is not part of a user's clone")
    return SHARED


@pytest.fixture
def f64():
    """Run a test with float64 as the default dtype (physics tests), restoring the previous default after."""
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    yield torch.float64
    torch.set_default_dtype(old)


@pytest.fixture(scope="module")
def one_thread():
    """One intra-op thread for a module of many tiny tensor ops: on a shared 2-core machine, more threads only add
    spin-wait. Use with ``pytestmark = pytest.mark.usefixtures("one_thread")``."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


@pytest.fixture(scope="session")
def model2():
    """The VCT-Derma Model 2 phantom."""
    import skinoptics as so

    return so.load_phantom("vct-derma-model2")
