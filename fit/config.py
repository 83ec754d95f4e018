"""Every setting of the fitter: one frozen dataclass, loaded strictly from YAML.

``configs/fit_paper.yaml`` holds the paper's values (and lists every key); any key can be
overridden in another YAML file. Unknown keys and values of the wrong type are errors.
Ablation switches (paper section "Ablation"): each loss weight (0 turns a loss off), ``shapes``
(``optimise``, ``random``: frozen at a random latent, ``cuboid``: the undeformed box),
``confidence`` (``full``, ``silhouette``, ``protrusion``, ``none``), ``depth_init`` (``mean``:
the paper's mu_z, ``median``: the depth map inside the mask), ``scorer`` and ``hypotheses``.
``depth_calibration: road`` (not in the paper) divides each car's depth by the local scale
error of the depth map measured on the road below it (``fit.road``); ``ground_weight`` (not in
the paper, 0 there) weights L_g, which keeps each car's bottom on that road (``fit.losses``);
``road_plane`` (both uses): ``level`` (``camera_height`` straight down) or ``fitted`` (the
normal fitted to the frame's near road, ``fit.road.fit_road_plane``). ``shape_init_norm`` (not in
the paper, 0 there: the draw is kept as it is) rescales each car's initial shape latent to this
norm; ``fit.fitter`` says why. ``dimension_prior`` (``l1``: the paper's L1 in metres;
``gaussian``: half the squared distance in standard deviations, ``fit.losses.dimension_loss``)
is the form of L_dim.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

from data_tools.config_file import load_yaml_config, strict_from_dict

from .parameters import Priors

HYPOTHESES = ("h", "h+15", "h-15", "-h", "random", "h+180")
SCORERS = ("loss", "image", "ssim")
SHAPES = ("optimise", "random", "cuboid")
CONFIDENCES = ("full", "silhouette", "protrusion", "none")
DEPTH_INITS = ("mean", "median")
DEPTH_CALIBRATIONS = ("none", "road")
ROAD_PLANES = ("level", "fitted")
DIMENSION_PRIORS = ("l1", "gaussian")


@dataclass(frozen=True)
class FitConfig:
    """See ``configs/fit_paper.yaml`` for what each field means."""

    steps: int = 150
    learning_rate: float = 0.03
    betas: tuple[float, float] = (0.5, 0.9)
    pixel_weight: float = 1.0
    box_weight: float = 1.0
    mask_weight: float = 1.0
    depth_weight: float = 0.2
    dimension_weight: float = 0.1
    dimension_prior: str = "l1"
    ground_weight: float = 0.0
    box_margin: float = 0.1
    crop_size: tuple[int, int] = (64, 64)
    crop_margin: float = 0.15
    min_height: float = 20.0
    border: float = 1.0
    mean_depth: float = 28.01
    std_depth: float = 16.32
    mean_dims: tuple[float, float, float] = (1.53, 1.63, 3.88)
    std_dims: tuple[float, float, float] = (0.14, 0.10, 0.43)
    depth_init: str = "mean"
    depth_init_offset: float = 1.0
    depth_calibration: str = "none"
    camera_height: float = 1.65
    road_plane: str = "level"
    yaw_init_std: float = 0.1
    latent_init_std: float = 0.01
    shape_init_norm: float = 0.0
    texture_init_norm: float = 0.0
    hypotheses: tuple[str, ...] = ("h", "h+15", "h-15", "-h", "random")
    scorer: str = "loss"
    hypothesis_scale: float = 0.5
    hypothesis_warmup: int = 0
    hypothesis_every: int = 1
    shapes: str = "optimise"
    confidence: str = "full"
    confidence_mask: float = 0.1
    confidence_protrusion: float = 0.03
    sigma: float = 0.5
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("betas", "crop_size", "mean_dims", "std_dims", "hypotheses"):
            value = getattr(self, name)
            if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
                raise ValueError(f"{name} must be a list, got {value!r}")
            object.__setattr__(self, name, tuple(value))
        for name in ("steps", "seed", "hypothesis_warmup", "hypothesis_every"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise ValueError(f"{name} must be an int >= 0, got {value!r}")
        numbers = ("learning_rate", "pixel_weight", "box_weight", "mask_weight", "depth_weight", "dimension_weight", "ground_weight", "box_margin",
                   "crop_margin", "min_height", "border", "mean_depth", "std_depth", "depth_init_offset", "camera_height", "yaw_init_std",
                   "latent_init_std", "shape_init_norm", "texture_init_norm", "confidence_mask", "confidence_protrusion", "sigma")
        for name in numbers:
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if not (len(self.crop_size) == 2 and all(isinstance(v, int) and v >= 8 for v in self.crop_size)):
            raise ValueError(f"crop_size must be two ints >= 8, got {self.crop_size}")
        if len(self.betas) != 2 or not all(0 <= b < 1 for b in self.betas):
            raise ValueError(f"betas must be two numbers in [0, 1), got {self.betas}")
        for name in ("mean_dims", "std_dims"):
            if len(getattr(self, name)) != 3 or not all(v > 0 for v in getattr(self, name)):
                raise ValueError(f"{name} must be three positive numbers (h, w, l), got {getattr(self, name)}")
        if not self.hypotheses or self.hypotheses[0] != "h" or not set(self.hypotheses) <= set(HYPOTHESES) or len(set(self.hypotheses)) != len(self.hypotheses):
            raise ValueError(f"hypotheses must start with 'h' and use each of {', '.join(HYPOTHESES)} at most once, got {list(self.hypotheses)}")
        for name, allowed in (("scorer", SCORERS), ("shapes", SHAPES), ("confidence", CONFIDENCES), ("depth_init", DEPTH_INITS),
                              ("depth_calibration", DEPTH_CALIBRATIONS), ("road_plane", ROAD_PLANES),
                              ("dimension_prior", DIMENSION_PRIORS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {', '.join(allowed)}, got {getattr(self, name)!r}")
        if not isinstance(self.hypothesis_scale, (int, float)) or isinstance(self.hypothesis_scale, bool) or not 0.125 <= self.hypothesis_scale <= 1:
            raise ValueError(f"hypothesis_scale must be in [0.125, 1], got {self.hypothesis_scale!r}")
        if self.std_depth <= 0 or self.sigma <= 0 or self.learning_rate <= 0 or self.camera_height <= 0:
            raise ValueError("std_depth, sigma, learning_rate and camera_height must be positive")

    @property
    def priors(self) -> Priors:
        return Priors(self.mean_depth, self.std_depth, self.mean_dims, self.std_dims)

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, values: dict) -> "FitConfig":
        return strict_from_dict(cls, values, "fit config")


def load_fit_config(path: str | Path) -> FitConfig:
    """A YAML fit config, strictly (one-line ``ValueError`` naming the file)."""
    return load_yaml_config(FitConfig, path)
