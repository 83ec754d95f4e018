"""The compiled hypothesis terms against their reference: ``render_mesh`` and ``fit.objective.losses``."""

import math

import pytest
import torch

from fit.objective.losses import depth_loss, mask_loss, pixel_loss
from fit.objective.scoring_kernels import image_terms
from prior import render_mesh
from prior.decoder import Decoder, DecoderConfig
from prior.render import RasterSettings, cube_template, face_neighbours


def _scene(rows=8, size=(24, 32), seed=0):
    """Decoded car meshes in several poses, some clipped by the crop, with random crops."""
    generator = torch.Generator().manual_seed(seed)
    decoder = Decoder(DecoderConfig(texture_size=8, texture_widths=(4, 4), shape_widths=(16,), grid_size=5))
    cars = rows // 2
    with torch.no_grad():
        decoded = decoder(torch.randn(cars, 8, generator=generator), torch.randn(cars, 8, generator=generator))
    car_of = torch.arange(cars).repeat_interleave(2)
    angle = torch.rand(rows, generator=generator) * 2 * math.pi
    c, s = torch.cos(angle), torch.sin(angle)
    zero, one = torch.zeros(rows), torch.ones(rows)
    rotation = torch.stack([c, zero, s, zero, one, zero, -s, zero, c], 1).reshape(rows, 3, 3)
    offset = torch.stack(
        [torch.rand(rows, generator=generator) - 0.5, zero, 3 + 3 * torch.rand(rows, generator=generator)], 1
    )
    verts = decoded.verts[car_of] * 2.0 @ rotation.transpose(1, 2) + offset[:, None]
    height, width = size
    K = torch.tensor([[30.0, 0, width / 2 - 0.5], [0, 30.0, height / 2 - 0.5], [0, 0, 1]]).repeat(rows, 1, 1)
    K[1::3, 0, 0] *= 1.7  # some renders larger than their crop
    observed = torch.rand(cars, height, width, 3, generator=generator)
    foreground = (torch.rand(cars, height, width, generator=generator) > 0.4).float()
    depth = torch.where(torch.rand(cars, height, width, generator=generator) > 0.2, 5.0, 0.0)
    return decoder, decoded.textures, verts, K, car_of, observed, foreground, depth


def _render(decoder, textures, verts, K, car_of, observed, settings=RasterSettings()):
    return render_mesh(
        verts,
        decoder.faces,
        K,
        observed.shape[1:3],
        textures=textures,
        face_uvs=decoder.face_uvs,
        face_tiles=decoder.face_tiles,
        texture_index=car_of,
        settings=settings,
    )


def _reference(decoder, textures, verts, K, car_of, observed, foreground, depth, settings):
    rendered = _render(decoder, textures, verts, K, car_of, observed, settings)
    coverage = (rendered.depth > 0).float()
    return {
        "pixel": pixel_loss(rendered.rgb, rendered.alpha, observed[car_of]),
        "mask": mask_loss(rendered.alpha, foreground[car_of]),
        "depth": depth_loss(rendered.depth, depth[car_of], foreground[car_of], coverage),
    }


def _kernel_args(decoder, textures, verts, K, car_of, observed, foreground, depth) -> list:
    """``image_terms``' positional arguments for a ``_scene``."""
    mesh = (decoder.faces, face_neighbours(decoder.faces), decoder.face_uvs, decoder.face_tiles)
    return [verts, K, *mesh, textures, car_of, observed, foreground, depth]


@pytest.mark.parametrize("sigma", [0.5, 1.5])
def test_terms_match_render_mesh_and_the_losses(sigma):
    decoder, textures, verts, K, car_of, observed, foreground, depth = _scene()
    settings = RasterSettings(sigma=sigma)
    expected = _reference(decoder, textures, verts, K, car_of, observed, foreground, depth, settings)
    got = image_terms(*_kernel_args(decoder, textures, verts, K, car_of, observed, foreground, depth), sigma=sigma)
    for name in ("pixel", "mask", "depth"):
        assert got[name].shape == (8,) and got[name].dtype == torch.float32
        torch.testing.assert_close(got[name], expected[name], rtol=1e-5, atol=1e-6, msg=name)
    assert (expected["mask"] < 0.99).all() and (expected["depth"] > 0).all()  # the renders are seen


@pytest.mark.parametrize("mode", ["centred", "both"])
def test_the_centred_depth_terms_match_the_losses(mode):
    decoder, textures, verts, K, car_of, observed, foreground, depth = _scene(seed=1)
    depth = torch.where(depth > 0, depth + torch.rand(depth.shape, generator=torch.Generator().manual_seed(2)), 0.0)
    rendered = _render(decoder, textures, verts, K, car_of, observed)
    args = (rendered.depth, depth[car_of], foreground[car_of], (rendered.depth > 0).float())
    centred = depth_loss(*args, centred=True)
    expected = centred if mode == "centred" else 0.5 * (depth_loss(*args) + centred)
    got = image_terms(*_kernel_args(decoder, textures, verts, K, car_of, observed, foreground, depth), depth_loss=mode)
    torch.testing.assert_close(got["depth"], expected, rtol=1e-5, atol=1e-5)
    assert (centred > 0).all() and not torch.allclose(centred, depth_loss(*args))
    with pytest.raises(ValueError, match="depth_loss must be one of absolute, centred, both, got 'median'"):
        image_terms(
            *_kernel_args(decoder, textures, verts, K, car_of, observed, foreground, depth), depth_loss="median"
        )


def test_a_mesh_behind_the_near_plane_draws_nothing():
    cube = cube_template(3, 8)
    verts = cube.verts[None] * 0.5 + torch.tensor([0.0, 0.0, 0.02])
    K = torch.tensor([[[20.0, 0, 7.5], [0, 20.0, 7.5], [0, 0, 1]]])
    observed = torch.full((1, 16, 16, 3), 0.5)
    got = image_terms(
        verts,
        K,
        cube.faces,
        face_neighbours(cube.faces),
        cube.face_uvs,
        cube.face_tiles,
        torch.rand(1, 6, 8, 8, 3),
        torch.zeros(1, dtype=torch.long),
        observed,
        torch.ones(1, 16, 16),
        torch.full((1, 16, 16), 3.0),
    )
    assert float(got["pixel"]) == 0.0 and float(got["mask"]) == 1.0 and float(got["depth"]) == 0.0


def test_mismatched_inputs_raise_instead_of_reading_out_of_bounds():
    args = _kernel_args(*_scene())
    coarse = cube_template(3, 8)
    with pytest.raises(ValueError, match=r"neighbour must be \(F, 3\) with F=192, got \(48, 3\)"):
        image_terms(*args[:3], face_neighbours(coarse.faces), *args[4:])
    with pytest.raises(ValueError, match=r"car_of must be in \[0, 3\], got values in \[1, 4\]"):
        image_terms(*args[:7], args[7] + 1, *args[8:])
    with pytest.raises(ValueError, match=r"foreground must be \(N, H, W\) with H=24, got \(4, 23, 32\)"):
        image_terms(*args[:9], args[9][:, 1:], args[10])
