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


@pytest.fixture(params=["torch", "numba"])
def selection_path(request, monkeypatch) -> str:
    """Runs a renderer test once on each path of the selection step (RasterSettings.selection)."""
    import importlib

    rasterize_module = importlib.import_module("prior.render.rasterize")
    monkeypatch.setattr(rasterize_module, "_use_kernels", lambda settings, device: request.param == "numba")
    return request.param
