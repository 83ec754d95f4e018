import os
from pathlib import Path

import pytest
import torch

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
torch.set_num_threads(1)

# MONODR_SHARED points at a copy of shared/ elsewhere; the default is the sibling folder.
SHARED = Path(os.environ.get("MONODR_SHARED", Path(__file__).resolve().parents[1].parent / "shared"))


@pytest.fixture
def shared_dir() -> Path:
    if not SHARED.is_dir():
        pytest.skip("../shared is not present")
    return SHARED


@pytest.fixture
def generator() -> torch.Generator:
    return torch.Generator().manual_seed(0)
