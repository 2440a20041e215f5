"""Shared test settings and fixtures: small thread counts, the ../shared fixtures, a tiny dataset and a tiny run.

The tiny dataset and run live under pytest's session base folder and are made once a session.
"""

import signal
from pathlib import Path

import pytest
import torch

from support import tiny_spec

THREADS = 2  # the CI machine's cores
torch.set_num_threads(THREADS)

SHARED = Path(__file__).resolve().parents[2] / "shared"


@pytest.fixture(autouse=True)
def _threads_as_the_session_set_them():
    """A test that runs a bench script in-process (which sets torch's threads) leaves the count as it
    was: the resume tests compare weights bit for bit with the tiny run, trained on these threads."""
    yield
    torch.set_num_threads(THREADS)


@pytest.fixture
def ctrl_c_reaches_the_process():
    """SIGINT handled as at a terminal (Python's KeyboardInterrupt), for the stop tests: a shell without job
    control starts its background jobs with SIGINT ignored, which recon rightly keeps ignored (and a child
    inherits), so those tests would otherwise depend on how pytest was started."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


@pytest.fixture
def shared_fixtures() -> Path:
    path = SHARED / "fixtures"
    if not path.is_dir():
        pytest.skip(f"the shared fixtures are not here ({path}): run the tests from a checkout beside ../shared")
    return path


@pytest.fixture(scope="session")
def tiny_data(tmp_path_factory) -> Path:
    from recon.core.run.datasets import ensure_dataset

    root = tmp_path_factory.getbasetemp() / "recon-tiny-data"
    return ensure_dataset(tiny_spec(), root, progress=False)


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory, tiny_data) -> Path:
    """A finished two-epoch run folder (not evaluated)."""
    from recon.core.engine.train import start

    root = tmp_path_factory.getbasetemp() / "recon-tiny-run"
    if not (root / "checkpoints" / "best.pt").is_file():
        start(tiny_spec(), tiny_data, root, quiet=True).fit()
    return root
