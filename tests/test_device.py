"""The renderer, decoder and fitter on ``MONODR_DEVICE`` (default cpu), against the CPU.

``MONODR_DEVICE=cuda make test`` runs these on a GPU: the fragments and gradients of the
vectorised selection path (the one CUDA takes) must match the CPU's, and a short fit must give
finite labels next to the CPU's. Without an accelerator every test here skips, saying why: a
CPU compared with itself cannot fail.
"""

import os

import numpy as np
import pytest
import torch

from fit.config import FitConfig
from fit.fitter import fit_frame
from fit.evidence.inputs import FrameInputs
from prior import render_mesh
from prior.decoder import Decoder, DecoderConfig
from prior.render import RasterSettings, cube_template, rasterize

from tests.fit.synthetic_frame import make_frame, two_cars

DEVICE = os.environ.get("MONODR_DEVICE", "cpu")


@pytest.fixture(scope="module")
def device() -> torch.device:
    if DEVICE == "cpu":
        pytest.skip("no accelerator named (MONODR_DEVICE=cuda): the CPU compared with itself cannot fail")
    if DEVICE.startswith("cuda") and not torch.cuda.is_available():
        pytest.skip(f"MONODR_DEVICE={DEVICE}: no CUDA device is available to this torch")
    return torch.device(DEVICE)


def _cube_scene(device):
    cube = cube_template(grid_size=5, texture_size=8)
    verts = (cube.verts + torch.tensor([0.2, -0.1, 4.0]))[None].repeat(2, 1, 1)
    verts[1] += torch.tensor([-0.4, 0.2, 1.0])
    K = torch.tensor([[[40.0, 0, 15.5], [0, 40.0, 11.5], [0, 0, 1]]]).repeat(2, 1, 1)
    textures = torch.rand(2, 6, 8, 8, 3, generator=torch.Generator().manual_seed(0))
    return cube, verts.to(device), K.to(device), textures.to(device)


def _render(where, settings: RasterSettings):
    """(fragments, render, gradient of the buffers' sum at the vertices) of the cube scene."""
    cube, verts, K, textures = _cube_scene(where)
    verts.requires_grad_(True)
    faces = cube.faces.to(where)
    fragments = rasterize(verts, faces, K, (24, 32), settings)
    out = render_mesh(
        verts,
        faces,
        K,
        (24, 32),
        textures=textures,
        face_uvs=cube.face_uvs.to(where),
        face_tiles=cube.face_tiles.to(where),
        settings=settings,
    )
    (out.rgb.sum() + out.alpha.sum() + out.depth.sum()).backward()
    return fragments, out, verts.grad


def test_fragments_and_gradients_match_the_cpu(device):
    # The device runs the vectorised selection (CUDA's path); the CPU reference runs the CPU's
    # own default, the compiled kernels: on a CPU-only machine the test still compares two paths.
    cpu_fragments, cpu_out, cpu_grad = _render("cpu", RasterSettings())
    fragments, out, grad = _render(device, RasterSettings(selection="torch"))
    assert torch.equal(fragments.face_index.cpu(), cpu_fragments.face_index)
    assert torch.allclose(fragments.depth.cpu(), cpu_fragments.depth, atol=1e-4)
    assert torch.allclose(out.rgb.cpu(), cpu_out.rgb, atol=1e-4)
    assert torch.allclose(out.alpha.cpu(), cpu_out.alpha, atol=1e-4)
    assert torch.allclose(grad.cpu(), cpu_grad, atol=1e-3, rtol=1e-3)


def test_a_short_fit_on_the_device_agrees_with_the_cpu(device):
    torch.manual_seed(0)
    decoder = Decoder(DecoderConfig(texture_size=16, texture_widths=(8, 8, 4), shape_widths=(32, 64))).eval()
    inputs, _ = make_frame(decoder, two_cars(decoder))
    frame = FrameInputs(inputs.frame_id, inputs.image, inputs.calib, inputs.detections, inputs.depth)
    config = FitConfig(steps=3)
    on_cpu = fit_frame(frame, decoder, config)
    on_device = fit_frame(frame, decoder.to(device), config, device)
    decoder.to("cpu")
    assert len(on_device.labels) == len(on_cpu.labels) == 2
    assert np.isfinite(on_device.labels.location).all()
    assert np.abs(on_device.labels.location - on_cpu.labels.location).max() < 0.05
