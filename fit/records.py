"""The fit's results as typed records: one ``CarFit`` a fitted car, one ``FrameFit`` a frame.

``CarFit.to_json`` gives the object that ``frames/<id>.json`` holds a car as (``docs/outputs.md``
documents the schema), and ``CarFit.from_json`` reads it back: the heading cue, the run report,
the run folder and ``export-mesh`` read cars through these attributes, never by string key.

Frames: camera frame x right, y down, z forward, metres (KITTI's rectified camera 2); angles in
radians; image boxes x1 y1 x2 y2 in pixels, pixel centres at integers.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields

from data_tools.kitti import Labels

# keys a car record holds only once set
OPTIONAL = ("heading_cue", "turned_by_cue", "lifter", "steps", "hypotheses_scored")
VARIABLES = ("offset", "depth", "dims", "yaw", "shape", "texture")

# One car as ``frames/<id>.json`` holds it (a car at 20 m, without the heading cue), for examples.
EXAMPLE_CAR = {
    "detection": 0,
    "finite": True,
    "score_2d": 0.9,
    "score_3d": 0.85,
    "location": [1.0, 1.65, 20.0],
    "dimensions": [1.5, 1.6, 3.9],
    "rotation_y": 0.1,
    "alpha": 0.05,
    "bbox": [600.0, 160.0, 680.0, 210.0],
    "variables": {"offset": [0.0, 0.0], "depth": 0.0, "dims": [0.0, 0.0, 0.0], "yaw": [0.0, 1.0]},
    "losses": {"mask": 0.1, "total": 0.3},
    "confidence": {"protrusion": 0.0, "mask_loss": 0.1},
    "depth_ratio": 1.0,
    "depth_tilt_share": 0.0,
    "hull_trust": None,
    "hull_slack": None,
    "mask_offset_px": 0,
    "hypothesis": "h",
    "heading_margin": None,
    "road_normal": [0.0, 1.0, 0.0],
    "size_cue": None,
    "size_cue_sigma": None,
    "truncated": False,
    "cut_edges": [],
}


@dataclass(frozen=True)
class CarFit:
    """One fitted car.

    detection: index of the car's detection among the frame's detections (``detections.json``
        order, after the category filter).
    finite: False where some part of the fitted box is not finite; such a car has no label row.
    score_2d: the detector's score, [0, 1]. score_3d: the written score (``confidence``).
    location: (3,) x y z, metres, camera frame: the bottom centre of the box (KITTI's).
    dimensions: (3,) h w l, metres. rotation_y: the box's yaw about the camera's y axis.
    alpha: the allocentric (observation) angle, KITTI's.
    bbox: (4,) pixels, the projected mesh's box clipped to the image.
    variables: the optimised variables in the fitter's own units (``fit.fitter.Variables``):
        offset (2,) box sizes, depth (standardised), dims (3,) standardised, yaw (2,) the
        (h_sin, h_cos) pair, shape and texture (D,) latents.
    losses: each loss term of ``fit.objective.losses.TERMS`` at the end of the fit, and "total".
    confidence: "protrusion" (share of the render outside the detection box) and "mask_loss".
    depth_ratio: observed / analytic road depth under the car (1 uncalibrated).
    depth_tilt_share: [0, 1], the share of the car's depth tilt that L_d left unpaid.
    hull_trust, hull_slack: L_hull's weight at the car and its slack (None without L_hull).
    mask_offset_px: pixels the mask moved when snapped onto the image's edges.
    hypothesis: the rotation hypothesis that won the last scored step ("h" without hypotheses).
    heading_margin: its score margin over the best turned-round hypothesis (None: none scored).
    road_normal: (3,) the road's unit normal the fit used, camera frame.
    size_cue, size_cue_sigma: (3,) the size cue's h w l, metres, and their relative sigmas
        (None without the cue).
    truncated: whether the image cuts the car (its box touches an image edge, ``border``);
        cut_edges: which edges, of "left", "top", "right", "bottom" (``fit.evidence.inputs.EDGES``).
    heading_cue: the heading cue's probability that the car faces the other way;
        turned_by_cue: whether the cue turned it (both None without the cue).
    lifter: the lifter's sigmas and flip probability (``fit.lifter.lift.lifter_record``; None
        without the lifter).
    steps: the Adam steps the car took (under ``steps`` where ``stop_window`` stopped it);
        hypotheses_scored: the steps that scored its rotation hypotheses (both None in records
        that predate them, and for ``lift-kitti``'s cars).
    """

    detection: int
    finite: bool
    score_2d: float
    score_3d: float
    location: tuple[float, ...]
    dimensions: tuple[float, ...]
    rotation_y: float
    alpha: float
    bbox: tuple[float, ...]
    variables: dict
    losses: dict
    confidence: dict
    depth_ratio: float
    depth_tilt_share: float
    hull_trust: float | None
    hull_slack: float | None
    mask_offset_px: int
    hypothesis: str
    heading_margin: float | None
    road_normal: tuple[float, ...]
    size_cue: tuple[float, ...] | None
    size_cue_sigma: tuple[float, ...] | None
    truncated: bool
    cut_edges: tuple[str, ...]
    heading_cue: float | None = None
    turned_by_cue: bool | None = None
    lifter: dict | None = None
    steps: int | None = None
    hypotheses_scored: int | None = None

    def to_json(self) -> dict:
        """The car as ``frames/<id>.json`` holds it: every field, the cue's two and the lifter's only once set.
        Non-finite numbers stay as they are (``fit.report.run_folder`` writes them as null)."""
        out = asdict(self)
        for key in OPTIONAL:
            if out[key] is None:
                del out[key]
        for key, value in out.items():
            if isinstance(value, tuple):
                out[key] = list(value)
        return out

    @classmethod
    def from_json(cls, record: dict) -> "CarFit":
        """A car from its ``frames/<id>.json`` object; JSON's null reads as NaN for the box's
        numbers (a non-finite fit). Raises ValueError naming a missing or unknown key.

        Example:
            >>> car = CarFit.from_json(EXAMPLE_CAR)
            >>> car.location[2], car.dimensions, car.heading_cue
            (20.0, (1.5, 1.6, 3.9), None)
            >>> CarFit.from_json(car.to_json()) == car
            True
            >>> CarFit.from_json({"detection": 0})
            Traceback (most recent call last):
            ...
            ValueError: car record: missing keys ['alpha', 'bbox', ...], unknown keys []
        """
        if not isinstance(record, dict):
            raise ValueError(f"a car record must be a JSON object, got {type(record).__name__}")
        names = {f.name for f in fields(cls)}
        missing = sorted(names - set(OPTIONAL) - set(record))
        unknown = sorted(set(record) - names)
        if missing or unknown:
            raise ValueError(f"car record: missing keys {missing}, unknown keys {unknown}")
        values = dict(record)
        for key in ("location", "dimensions", "bbox", "road_normal", "size_cue", "size_cue_sigma"):
            if values[key] is not None:
                values[key] = tuple(math.nan if v is None else float(v) for v in values[key])
        values["cut_edges"] = tuple(str(edge) for edge in values["cut_edges"])
        for key in ("score_2d", "score_3d", "rotation_y", "alpha"):
            values[key] = math.nan if values[key] is None else float(values[key])
        return cls(**values)


@dataclass(frozen=True)
class FrameFit:
    """Result of one frame: KITTI labels (with scores; the finite cars in ``cars`` order), one
    ``CarFit`` a fitted car, seconds by part (``fit.fitter.TIMED``, the preparation's parts,
    "heading_cue" and "total"), and ``road``: how the road and the map's calibration were
    chosen ("map": the map's kind and why, "plane", "depth_calibration";
    ``fit.observe.choose_road``). A frame without usable cars has empty labels and no cars."""

    frame_id: str
    labels: Labels
    cars: list[CarFit]
    timings: dict = field(default_factory=dict)
    road: dict = field(default_factory=dict)
