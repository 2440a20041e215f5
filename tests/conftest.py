"""Shared test settings: small thread counts and the location of ../shared fixtures."""

from pathlib import Path

import pytest
import torch

torch.set_num_threads(2)

SHARED = Path(__file__).resolve().parents[2] / "shared"


@pytest.fixture
def shared_fixtures() -> Path:
    path = SHARED / "fixtures"
    if not path.is_dir():
        pytest.skip(f"the shared fixtures are not here ({path}): run the tests from a checkout beside ../shared")
    return path
