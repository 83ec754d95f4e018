"""The latent interpolation notebook runs headless against a randomly initialised decoder."""

import os
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # fits or trains for real: `pytest -m 'not slow'` leaves it out

nbformat = pytest.importorskip("nbformat", reason="the [notebook] extra is not installed")
NotebookClient = pytest.importorskip("nbclient", reason="the [notebook] extra is not installed").NotebookClient

ROOT = Path(__file__).resolve().parents[1]


def test_latent_notebook_executes_and_saves_its_figures(tmp_path, monkeypatch):
    monkeypatch.setenv("MONODR_WEIGHTS", "random")
    monkeypatch.setenv("MONODR_OUTPUTS", str(tmp_path))
    monkeypatch.setenv("PYTHONPATH", str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    notebook = nbformat.read(ROOT / "notebooks" / "latent_interpolation.ipynb", as_version=4)
    NotebookClient(notebook, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(ROOT)}}).execute()
    for name in ("shape_slerp.png", "texture_slerp.png", "random_samples.png"):
        assert (tmp_path / name).stat().st_size > 1000
    assert any(
        "decoder: random" in "".join(o.get("text", "") for o in c.get("outputs", []))
        for c in notebook.cells
        if c.cell_type == "code"
    )
