"""Every setting of the fitter: one frozen dataclass whose defaults are ``fit-kitti``'s.

``configs/fit.yaml`` lists and documents every key at its default; other configs list only
what they change (``configs/fit_paper.yaml``: the paper's settings; ``configs/fit_kitti.yaml``:
real KITTI frames) and ``fit-kitti --set key=value`` changes single keys. Unknown keys and
values of the wrong type are errors. The ablation switches of the paper are the loss weights
(0 turns a loss off), ``shapes``, ``confidence``, ``depth_init``, ``scorer`` and ``hypotheses``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

from data_tools.config_file import load_yaml_config, require_number, strict_from_dict

from fit.objective.confidence import MODES as CONFIDENCE_MODES
from fit.objective.losses import CENTRED_SHARES, WEIGHTS
from fit.parameters import Priors

HYPOTHESES = ("h", "h+15", "h-15", "-h", "random", "h+180")
SCORERS = ("loss", "image", "ssim")
TURN_SCORERS = ("loss", "image")
SHAPES = ("optimise", "random", "cuboid")
DEPTH_INITS = ("mean", "median")
DEPTH_CALIBRATIONS = ("none", "road", "road+contact")
ROAD_PLANES = ("level", "fitted")
GROUND_SIGMAS = ("stated", "checked")
DIMENSION_PRIORS = ("l1", "gaussian", "student")
CUES = ("bundled", "none")  # heading_cue and size_cue: or a train-heading / train-size .safetensors path
DEPTH_LOSSES = tuple(CENTRED_SHARES)
CHOICES = {
    "scorer": SCORERS,
    "turn_scorer": TURN_SCORERS,
    "shapes": SHAPES,
    "confidence": CONFIDENCE_MODES,
    "depth_init": DEPTH_INITS,
    "depth_calibration": DEPTH_CALIBRATIONS,
    "road_plane": ROAD_PLANES,
    "ground_sigma": GROUND_SIGMAS,
    "dimension_prior": DIMENSION_PRIORS,
    "depth_loss": DEPTH_LOSSES,
    "hypothesis_depth_loss": DEPTH_LOSSES,
}
NON_NEGATIVE = (
    "learning_rate",
    "final_learning_rate",
    *WEIGHTS,
    "box_margin",
    "depth_tilt_spread",
    "hull_scatter_margin",
    "crop_margin",
    "min_height",
    "border",
    "min_cut_extent",
    "mean_depth",
    "std_depth",
    "depth_init_offset",
    "camera_height",
    "yaw_init_std",
    "latent_init_std",
    "shape_init_norm",
    "texture_init_norm",
    "confidence_mask",
    "confidence_protrusion",
    "sigma",
)


@dataclass(frozen=True)
class FitConfig:
    """Every fitter setting; the defaults are ``fit-kitti``'s (``configs/fit.yaml`` documents each key).

    Grouped by concern: the optimiser, the losses (``LOSS_WEIGHTS`` names the weights), the
    crops and detections, the priors of the parameterisation, the start, the rotation
    hypotheses, the road and the depth map, the shapes, the confidence, the renderer.
    """

    # optimiser
    steps: int = 100
    learning_rate: float = 0.03
    decay_fraction: float = 0.5
    final_learning_rate: float = 0.0
    betas: tuple[float, float] = (0.5, 0.9)
    # losses
    pixel_weight: float = 1.0
    box_weight: float = 1.0
    mask_weight: float = 1.0
    depth_weight: float = 0.2
    dimension_weight: float = 0.01
    ground_weight: float = 5.0
    hull_weight: float = 5.0
    dimension_prior: str = "student"
    depth_loss: str = "absolute"
    depth_tilt_spread: float = 0.0
    box_margin: float = 0.1
    # crops and detections
    crop_size: tuple[int, int] = (64, 64)
    crop_margin: float = 0.15
    min_height: float = 20.0
    border: float = 1.0
    min_cut_extent: float = 0.0
    occluder_margin: float = 0.0
    min_score: float = 0.0
    mask_snap_px: int = 3
    # priors of the parameterisation
    mean_depth: float = 28.01
    std_depth: float = 16.32
    mean_dims: tuple[float, float, float] = (1.53, 1.63, 3.88)
    std_dims: tuple[float, float, float] = (0.14, 0.10, 0.43)
    # start
    depth_init: str = "median"
    depth_init_offset: float = 1.0
    yaw_init_std: float = 0.1
    latent_init_std: float = 0.01
    shape_init_norm: float = 1.0
    texture_init_norm: float = 0.0
    # rotation hypotheses
    hypotheses: tuple[str, ...] = ("h", "h+15", "h-15", "-h", "random", "h+180")
    scorer: str = "loss"
    turn_scorer: str = "loss"
    hypothesis_depth_loss: str = "both"
    hypothesis_scale: float = 0.5
    hypothesis_warmup: int = 0
    hypothesis_every: int = 1
    hypothesis_mesh_step: int = 2
    coarse_steps: int = 50
    hypothesis_settle: int = 5
    hypothesis_settle_margin: float = 0.01
    hypothesis_settled_every: int = 5
    # per-car stop: a car whose box and loss have stopped moving takes no more steps
    stop_window: int = 10
    stop_move: float = 0.02
    stop_turn: float = 0.5
    stop_loss: float = 0.002
    # road and depth map
    depth_calibration: str = "road+contact"
    contact_map_sigma: float = 0.01
    contact_edge_px: float = 1.5
    ground_sigma: str = "stated"
    camera_height: float = 1.65
    road_plane: str = "level"
    ranging_share: float = 0.3
    ranging_tolerance: float = 0.03
    ranging_min_tilt: float = 1.0
    hull_trust_sigma: float = 0.005
    hull_cap: float = 1.5
    hull_scatter_margin: float = 1.0
    # size cue (fit/cues/size.py): each car's starting length
    size_cue: str = "bundled"
    # heading cue (fit/cues/heading.py): turns cars round after the fit
    heading_cue: str = "bundled"
    heading_cue_threshold: float = 0.0
    heading_cue_margin_weight: float = 0.0
    # lifter (fit/lifter/): each car starts at the lifter's box
    lifter: str = "bundled"
    # shapes, confidence, renderer, randomness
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
        require_number(self.steps, "steps", 1, integer=True)  # 0 steps would write the starting boxes
        for name in (
            "seed",
            "hypothesis_warmup",
            "hypothesis_every",
            "mask_snap_px",
            "hypothesis_settle",
            "stop_window",
            "coarse_steps",
        ):
            require_number(getattr(self, name), name, 0, integer=True)
        for name in NON_NEGATIVE:
            require_number(getattr(self, name), name, 0)
        for name in (
            "std_depth",
            "sigma",
            "learning_rate",
            "camera_height",
            "contact_map_sigma",
            "contact_edge_px",
            "hull_trust_sigma",
            "hull_cap",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        require_number(self.min_score, "min_score", 0, 1)
        require_number(self.occluder_margin, "occluder_margin", 0, 0.9)
        require_number(self.ranging_share, "ranging_share", 0, 1)
        require_number(self.ranging_tolerance, "ranging_tolerance", 0, 1)
        require_number(self.ranging_min_tilt, "ranging_min_tilt", 0, 90)
        require_number(self.hypothesis_scale, "hypothesis_scale", 0.125, 1)
        require_number(self.hypothesis_mesh_step, "hypothesis_mesh_step", 1, integer=True)
        require_number(self.hypothesis_settled_every, "hypothesis_settled_every", 1, integer=True)
        for name in ("hypothesis_settle_margin", "stop_move", "stop_turn", "stop_loss"):
            require_number(getattr(self, name), name, 0)
        require_number(self.decay_fraction, "decay_fraction", 0, 1)
        if not (
            len(self.crop_size) == 2
            and all(isinstance(v, int) and not isinstance(v, bool) and v >= 8 for v in self.crop_size)
        ):
            raise ValueError(f"crop_size must be two ints >= 8, got {list(self.crop_size)}")
        if len(self.betas) != 2:
            raise ValueError(f"betas must be two numbers in [0, 1), got {list(self.betas)}")
        for index, beta in enumerate(self.betas):
            require_number(beta, f"betas[{index}]", 0, 0.999999)
        for name in ("mean_dims", "std_dims"):
            values = getattr(self, name)
            if len(values) != 3:
                raise ValueError(f"{name} must be three positive numbers (h, w, l), got {list(values)}")
            for index, value in enumerate(values):
                require_number(value, f"{name}[{index}]", 1e-6)
        if (
            not self.hypotheses
            or self.hypotheses[0] != "h"
            or not set(self.hypotheses) <= set(HYPOTHESES)
            or len(set(self.hypotheses)) != len(self.hypotheses)
        ):
            raise ValueError(
                f"hypotheses must start with 'h' and use each of {', '.join(HYPOTHESES)} at most once, "
                f"got {list(self.hypotheses)}"
            )
        for name, allowed in CHOICES.items():
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {', '.join(allowed)}, got {getattr(self, name)!r}")
        require_number(self.heading_cue_threshold, "heading_cue_threshold", -20, 20)
        require_number(self.heading_cue_margin_weight, "heading_cue_margin_weight", 0)
        for key in ("heading_cue", "size_cue", "lifter"):
            cue = getattr(self, key)
            if not (isinstance(cue, str) and (cue in CUES or cue.endswith(".safetensors"))):
                raise ValueError(f"{key} must be bundled, none or a .safetensors path, got {cue!r}")
        if self.turn_scorer != "loss" and self.scorer != "loss":
            raise ValueError(f"turn_scorer: {self.turn_scorer} needs scorer: loss, got scorer: {self.scorer}")

    @property
    def priors(self) -> Priors:
        return Priors(self.mean_depth, self.std_depth, self.mean_dims, self.std_dims)

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, values: dict) -> "FitConfig":
        return strict_from_dict(cls, values, "fit config")


def load_fit_config(path: str | Path | None = None, overrides: dict | None = None) -> FitConfig:
    """``FitConfig``'s defaults, then the YAML file (only the keys it changes), then ``overrides``
    (``data_tools.config_file.parse_overrides``); strict, one-line ``ValueError`` naming the file.

    Example:
        >>> from configs import config_path
        >>> paper = load_fit_config(config_path("fit_paper.yaml"), {"steps": 20})
        >>> paper.steps, paper.depth_init, FitConfig().depth_init
        (20, 'mean', 'median')
    """
    return load_yaml_config(FitConfig, path, overrides)
