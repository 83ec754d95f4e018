import pytest
import torch

from prior.decoder import Decoded, Decoder, DecoderConfig, mirror_vertex_index
from prior.render.mesh_template import cube_template, subgrid_index

TINY = DecoderConfig(grid_size=3, texture_size=8, texture_base=4, shape_widths=(6,), texture_widths=(2, 2))


def test_shapes_bound_and_template_layout(generator):
    decoder = Decoder(DecoderConfig(texture_size=16, texture_widths=(8, 4, 4)))
    out = decoder(torch.randn(3, 8, generator=generator), torch.randn(3, 8, generator=generator))
    assert isinstance(out, Decoded)
    assert out.verts.shape == (3, 1538, 3) and out.textures.shape == (3, 6, 16, 16, 3)
    assert float(out.verts.detach().abs().max()) <= 0.6
    assert float(out.textures.detach().min()) > 0 and float(out.textures.detach().max()) < 1
    assert decoder.faces.shape == (3072, 3)


def test_initial_shape_is_the_car_sized_base(generator):
    decoder = Decoder(DecoderConfig(texture_size=16, texture_widths=(8, 4, 4)))
    verts = decoder.decode_shape(torch.randn(2, 8, generator=generator))
    extent = verts.amax(1) - verts.amin(1)
    assert torch.allclose(extent, torch.tensor([1.0, 0.4, 0.42]).expand(2, 3), atol=0.02)


def test_latents_are_projected_onto_the_sphere(generator):
    decoder = Decoder(TINY)
    z, t = torch.randn(2, 8, generator=generator), torch.randn(2, 8, generator=generator)
    a, b = decoder(z, t), decoder(3.0 * z, 0.5 * t)
    assert torch.allclose(a.verts, b.verts, atol=1e-6) and torch.allclose(a.textures, b.textures, atol=1e-6)


def test_mirror_index_is_an_involution_onto_negated_z():
    template = cube_template()
    mirror = mirror_vertex_index(template)
    assert torch.equal(mirror[mirror], torch.arange(template.num_verts))
    assert torch.allclose(template.verts[mirror], template.verts * torch.tensor([1.0, 1.0, -1.0]))


def test_symmetry_of_shape_and_texture(generator):
    decoder = Decoder(DecoderConfig(texture_size=16, texture_widths=(8, 4, 4)))
    with torch.no_grad():  # break the initial near-symmetry so the test can fail
        for p in decoder.parameters():
            p.add_(0.3 * torch.randn(p.shape, generator=generator))
    out = decoder(torch.randn(2, 8, generator=generator), torch.randn(2, 8, generator=generator))
    mirror = decoder.mirror
    assert torch.allclose(out.verts[:, mirror] * torch.tensor([1.0, 1.0, -1.0]), out.verts, atol=1e-6)
    assert torch.allclose(out.textures[:, 4], out.textures[:, 5])
    assert torch.allclose(out.textures[:, :4], out.textures[:, :4].flip(2))
    free = Decoder(DecoderConfig(texture_size=16, texture_widths=(8, 4, 4), symmetric=False))
    free.load_state_dict(decoder.state_dict())
    loose = free(torch.randn(2, 8, generator=generator), torch.randn(2, 8, generator=generator))
    assert not torch.allclose(loose.textures[:, 4], loose.textures[:, 5])


def test_shape_on_a_vertex_subset_is_the_full_decode_picked(generator):
    decoder = Decoder(DecoderConfig(texture_size=16, texture_widths=(8, 4, 4)))
    with torch.no_grad():  # offsets away from the base, so that every vertex moves on its own
        decoder.shape_net[-1].weight.normal_(0.0, 0.05, generator=generator)
    index = subgrid_index(cube_template(17, 16), cube_template(9, 16))  # every second grid line
    shape = torch.randn(3, 8, generator=generator)
    full, picked = decoder.decode_shape(shape), decoder.decode_shape(shape, decoder.vertex_subset(index))
    assert picked.shape == (3, index.numel(), 3)
    assert torch.allclose(picked, full[:, index], atol=1e-6)
    assert not torch.allclose(full[:, index], full[:, index.flip(0)])
    with pytest.raises(ValueError, match="must hold the mirror image of each"):
        decoder.vertex_subset(index[:5])
    with pytest.raises(ValueError, match="vertex_index must be int64, got torch.int32"):
        decoder.vertex_subset(index.int())
    with pytest.raises(ValueError, match=r"vertex_index must hold template vertices in \[0, 1538\)"):
        decoder.vertex_subset(torch.tensor([0, 5000]))


def test_gradcheck_on_a_vertex_subset_float64(generator):
    decoder = Decoder(TINY).double()
    index = torch.arange(decoder.num_verts)[decoder.mirror != torch.arange(decoder.num_verts)]
    z = torch.randn(2, 8, dtype=torch.float64, generator=generator, requires_grad=True)
    subset = decoder.vertex_subset(index)
    assert torch.autograd.gradcheck(lambda a: decoder.decode_shape(a, subset), (z,))


def test_bad_inputs_and_configs():
    decoder = Decoder(TINY)
    with pytest.raises(ValueError, match=r"shape must be \(B, 8\), got \(2, 4\)"):
        decoder.decode_shape(torch.zeros(2, 4))
    with pytest.raises(ValueError, match="same batch size"):
        decoder(torch.ones(2, 8), torch.ones(3, 8))
    with pytest.raises(ValueError, match="texture_size must be texture_base"):
        DecoderConfig(texture_size=24)
    with pytest.raises(ValueError, match="texture_widths must have 3 entries"):
        DecoderConfig(texture_size=16, texture_widths=(8, 4))
    with pytest.raises(ValueError, match="unknown key 'colour'"):
        DecoderConfig.from_dict({"colour": 1})
    assert DecoderConfig.from_dict(TINY.to_dict()) == TINY


def test_gradcheck_float64(generator):
    decoder = Decoder(TINY).double()
    z = torch.randn(2, 8, dtype=torch.float64, generator=generator, requires_grad=True)
    t = torch.randn(2, 8, dtype=torch.float64, generator=generator, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a: decoder.decode_shape(a), (z,))
    assert torch.autograd.gradcheck(lambda b: decoder.decode_texture(b), (t,))


def test_upsampled_conv_is_upsample_then_conv():
    # The slow reference: nearest 2x upsampling, then the 5 x 5 convolution (float64, any size).
    from prior.decoder import upsampled_conv

    generator = torch.Generator().manual_seed(0)
    x = torch.randn(2, 3, 5, 7, generator=generator, dtype=torch.float64)
    weight = torch.randn(4, 3, 5, 5, generator=generator, dtype=torch.float64)
    bias = torch.randn(4, generator=generator, dtype=torch.float64)
    upsampled = torch.nn.functional.interpolate(x, scale_factor=2, mode="nearest")
    expected = torch.nn.functional.conv2d(upsampled, weight, bias, padding=2)
    assert torch.allclose(upsampled_conv(x, weight, bias), expected, atol=1e-12)
    leaf = x.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda v: upsampled_conv(v, weight, bias), (leaf,))
    with pytest.raises(ValueError, match=r"weight must be \(C_out, C_in, 5, 5\), got \(4, 3, 3, 3\)"):
        upsampled_conv(x, weight[..., 1:4, 1:4], bias)
