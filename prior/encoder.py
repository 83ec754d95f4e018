"""The image encoder: a ResNet-18 with two heads that give the 8-d shape and texture codes.

The backbone is written here (torchvision does not import beside the CPU torch these machines
use) with torchvision's parameter and buffer names, so ``resnet18().state_dict()`` from
torchvision loads into ``Encoder.backbone`` unchanged (``fc`` included, though the heads read
the 512-d pooled features before it).

Input: (B, H, W, 3) float RGB in [0, 1], channels-last like every image buffer in monodr; it
is normalised with ImageNet's mean and standard deviation (what torchvision's weights expect).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from .render.checks import check_tensor
from .sphere import normalize

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class BasicBlock(nn.Module):
    """ResNet's two 3 x 3 convolutions with an identity (or 1 x 1 projection) shortcut."""

    def __init__(self, cin: int, cout: int, stride: int):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.downsample = None
        if stride != 1 or cin != cout:
            self.downsample = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shortcut = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        return self.relu(self.bn2(self.conv2(out)) + shortcut)


class ResNet18(nn.Module):
    """ResNet-18 (He et al. 2016) with torchvision's module names; ``features`` gives (B, 512)."""

    def __init__(self, num_classes: int = 1000):
        super().__init__()
        self.conv1 = nn.Conv2d(3, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        widths = (64, 128, 256, 512)
        cin = 64
        for index, width in enumerate(widths):
            stride = 1 if index == 0 else 2
            setattr(
                self, f"layer{index + 1}", nn.Sequential(BasicBlock(cin, width, stride), BasicBlock(width, width, 1))
            )
            cin = width
        self.avgpool = nn.AdaptiveAvgPool2d(1)
        self.fc = nn.Linear(512, num_classes)
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                nn.init.kaiming_normal_(module.weight, mode="fan_out", nonlinearity="relu")
        # Zero the last BN of each block: every block starts as the identity (trains faster).
        for module in self.modules():
            if isinstance(module, BasicBlock):
                nn.init.zeros_(module.bn2.weight)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """x: (B, 3, H, W) normalised images, channels-first. Returns (B, 512)."""
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        x = self.layer4(self.layer3(self.layer2(self.layer1(x))))
        return torch.flatten(self.avgpool(x), 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc(self.features(x))


@dataclass(frozen=True)
class Codes:
    """Encoder output. shape, texture: (B, D) float32, unit norm."""

    shape: torch.Tensor
    texture: torch.Tensor


class Encoder(nn.Module):
    """images (B, H, W, 3) float in [0, 1] -> Codes (unit-norm shape and texture latents)."""

    def __init__(self, latent_size: int = 8):
        super().__init__()
        self.backbone = ResNet18()
        self.shape_head = nn.Linear(512, latent_size)
        self.texture_head = nn.Linear(512, latent_size)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, images: torch.Tensor) -> Codes:
        check_tensor(images, "images", ("B", "H", "W", 3), floating=True)
        x = (images.permute(0, 3, 1, 2) - self.mean) / self.std
        features = self.backbone.features(x.contiguous(memory_format=torch.channels_last))
        return Codes(shape=normalize(self.shape_head(features)), texture=normalize(self.texture_head(features)))
