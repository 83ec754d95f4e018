import pytest
import torch

from prior.encoder import Encoder, ResNet18


def torchvision_resnet18_keys() -> dict:
    """torchvision.models.resnet18().state_dict() names and shapes, from its documented layout:
    conv1 / bn1, layer1..layer4 of two BasicBlocks (conv1, bn1, conv2, bn2; downsample.0 / .1
    on the first block of layers 2-4), fc (1000 x 512)."""
    keys = {"conv1.weight": (64, 3, 7, 7)}

    def bn(prefix, width):
        keys.update(
            {
                f"{prefix}.weight": (width,),
                f"{prefix}.bias": (width,),
                f"{prefix}.running_mean": (width,),
                f"{prefix}.running_var": (width,),
                f"{prefix}.num_batches_tracked": (),
            }
        )

    bn("bn1", 64)
    cin = 64
    for layer, width in enumerate((64, 128, 256, 512), start=1):
        for block in range(2):
            p = f"layer{layer}.{block}"
            keys[f"{p}.conv1.weight"] = (width, cin if block == 0 else width, 3, 3)
            bn(f"{p}.bn1", width)
            keys[f"{p}.conv2.weight"] = (width, width, 3, 3)
            bn(f"{p}.bn2", width)
            if block == 0 and layer > 1:
                keys[f"{p}.downsample.0.weight"] = (width, cin, 1, 1)
                bn(f"{p}.downsample.1", width)
        cin = width
    keys["fc.weight"] = (1000, 512)
    keys["fc.bias"] = (1000,)
    return keys


def test_backbone_loads_a_torchvision_state_dict_unchanged(generator):
    expected = torchvision_resnet18_keys()
    assert len(expected) == 122  # torchvision's resnet18 state dict has 122 entries
    state = {k: (torch.randn(s, generator=generator) if s else torch.tensor(7)) for k, s in expected.items()}
    for k in state:
        if k.endswith("running_var"):
            state[k] = state[k].abs() + 0.5
    backbone = ResNet18()
    assert {k: tuple(v.shape) for k, v in backbone.state_dict().items()} == expected
    backbone.load_state_dict(state, strict=True)
    assert torch.equal(backbone.layer3[0].downsample[0].weight, state["layer3.0.downsample.0.weight"])
    assert sum(p.numel() for p in backbone.parameters()) == 11689512  # torchvision's documented count


def test_encoder_codes_are_unit_norm_and_shaped(generator):
    encoder = Encoder().eval()
    codes = encoder(torch.rand(3, 64, 64, 3, generator=generator))
    assert codes.shape.shape == (3, 8) and codes.texture.shape == (3, 8)
    assert torch.allclose(codes.shape.norm(dim=1), torch.ones(3), atol=1e-5)
    assert torch.allclose(codes.texture.norm(dim=1), torch.ones(3), atol=1e-5)
    # Different images give different codes.
    assert (codes.shape[0] - codes.shape[1]).abs().max() > 1e-4


def test_encoder_bad_input():
    with pytest.raises(ValueError, match=r"images must be \(B, H, W, 3\), got \(2, 3, 64, 64\)"):
        Encoder()(torch.zeros(2, 3, 64, 64))


def test_encoder_gradients_reach_the_first_layer(generator):
    encoder = Encoder()
    codes = encoder(torch.rand(2, 32, 32, 3, generator=generator))
    (codes.shape[:, 0].sum() + codes.texture[:, 1].sum()).backward()
    assert encoder.backbone.conv1.weight.grad.abs().sum() > 0
