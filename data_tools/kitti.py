"""KITTI object-detection formats: label files and calibration files.

Labels, one object a line: ``type trunc occ alpha x1 y1 x2 y2 h w l x y z ry [score]``.
Location (x, y, z) is the bottom centre of the 3D box in the rectified camera frame (x right, y
down, z forward, metres); dimensions are height, width, length; ``ry = 0`` points the length
axis along camera +x; ``alpha = ry - atan2(x, z)``.

Calibration: ``P0..P3`` (3 x 4), ``R0_rect`` (3 x 3), ``Tr_velo_to_cam`` and
``Tr_imu_to_velo`` (3 x 4). Project onto image_2 with the full ``P2``, whose last column is a
real translation (about 6 cm of baseline) that must not be dropped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence
import warnings

import numpy as np


class KittiFormatError(ValueError):
    """A malformed line; the message names the file and the line number."""


_CALIB_SHAPES = {
    "P0": (3, 4),
    "P1": (3, 4),
    "P2": (3, 4),
    "P3": (3, 4),
    "R0_rect": (3, 3),
    "R_rect": (3, 3),
    "Tr_velo_to_cam": (3, 4),
    "Tr_velo_cam": (3, 4),
    "Tr_imu_to_velo": (3, 4),
    "Tr_imu_velo": (3, 4),
}


@dataclass(frozen=True)
class Labels:
    """The objects of one frame, as parallel arrays (N objects).

    type: (N,) str; truncated, alpha, rotation_y, score: (N,) float64 (score NaN without a
    score column); occluded: (N,) int64; bbox: (N, 4) x1 y1 x2 y2 pixels; dimensions: (N, 3)
    h w l metres; location: (N, 3) bottom centre, camera frame, metres.
    """

    type: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=object))
    truncated: np.ndarray = field(default_factory=lambda: np.zeros(0))
    occluded: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    alpha: np.ndarray = field(default_factory=lambda: np.zeros(0))
    bbox: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    dimensions: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    location: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    rotation_y: np.ndarray = field(default_factory=lambda: np.zeros(0))
    score: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __len__(self) -> int:
        return int(self.type.shape[0])

    def select(self, keep: np.ndarray) -> "Labels":
        """A new ``Labels`` with only the rows ``keep`` (bool mask or indices)."""
        return Labels(**{name: getattr(self, name)[keep] for name in self.__dataclass_fields__})

    @staticmethod
    def concatenate(parts: Sequence["Labels"]) -> "Labels":
        if not parts:
            return Labels()
        return Labels(
            **{name: np.concatenate([getattr(p, name) for p in parts]) for name in Labels.__dataclass_fields__}
        )


def _number(token: str, path: str, line_number: int, column: str) -> float:
    try:
        value = float(token)
    except ValueError:
        raise KittiFormatError(f"{path}:{line_number}: {column} must be a number, got {token!r}") from None
    if not math.isfinite(value):
        raise KittiFormatError(f"{path}:{line_number}: {column} must be finite, got {token!r}")
    return value


_COLUMNS = (
    "truncated",
    "occluded",
    "alpha",
    "x1",
    "y1",
    "x2",
    "y2",
    "h",
    "w",
    "l",
    "x",
    "y",
    "z",
    "rotation_y",
    "score",
)


def parse_label_line(line: str, path: str = "<string>", line_number: int = 1) -> list:
    """One label line to ``[type, 14 or 15 floats]``; raises ``KittiFormatError``."""
    tokens = line.split()
    if len(tokens) not in (15, 16):
        raise KittiFormatError(f"{path}:{line_number}: expected 15 columns (16 with a score), got {len(tokens)}")
    values = [_number(t, path, line_number, c) for t, c in zip(tokens[1:], _COLUMNS)]
    if tokens[0] != "DontCare" and any(v < 0 for v in values[7:10]):
        raise KittiFormatError(f"{path}:{line_number}: dimensions must be non-negative, got h w l = {values[7:10]}")
    if values[1] != int(values[1]):
        raise KittiFormatError(f"{path}:{line_number}: occluded must be an integer, got {tokens[2]!r}")
    return [tokens[0]] + values


def parse_labels(text: str, path: str = "<string>", *, lenient: bool = False) -> Labels:
    """Parse a label file's text. ``lenient`` skips malformed lines with a warning."""
    rows = []
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            rows.append(parse_label_line(line, path, number))
        except KittiFormatError as error:
            if not lenient:
                raise
            warnings.warn(f"skipping malformed line: {error}", stacklevel=2)
    if not rows:
        return Labels()
    types = np.array([r[0] for r in rows], dtype=object)
    values = np.array([r[1:15] + ([r[15]] if len(r) == 16 else [math.nan]) for r in rows], dtype=np.float64)
    return Labels(
        type=types,
        truncated=values[:, 0],
        occluded=values[:, 1].astype(np.int64),
        alpha=values[:, 2],
        bbox=values[:, 3:7],
        dimensions=values[:, 7:10],
        location=values[:, 10:13],
        rotation_y=values[:, 13],
        score=values[:, 14],
    )


def read_labels(path: str | Path, *, lenient: bool = False) -> Labels:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise KittiFormatError(f"{path}: cannot read label file ({error.strerror})") from None
    return parse_labels(text, str(path), lenient=lenient)


def _integral(value: float) -> str:
    return str(int(value)) if float(value).is_integer() else f"{value:.2f}"


def format_labels(labels: Labels) -> str:
    """KITTI text for ``labels``: two decimals (scores four), DontCare sentinels as integers,
    as in the official files, so well-formed files round-trip to the byte."""
    lines = []
    for i in range(len(labels)):
        kind = str(labels.type[i])
        dont_care = kind == "DontCare"
        scalar = _integral if dont_care else (lambda v: f"{v:.2f}")
        fields = [kind, scalar(labels.truncated[i]), str(int(labels.occluded[i])), scalar(labels.alpha[i])]
        fields += [f"{v:.2f}" for v in labels.bbox[i]]
        fields += [scalar(v) for v in labels.dimensions[i]]
        fields += [scalar(v) for v in labels.location[i]]
        fields.append(scalar(labels.rotation_y[i]))
        if not math.isnan(labels.score[i]):
            fields.append(f"{labels.score[i]:.4f}")
        lines.append(" ".join(fields))
    return "".join(line + "\n" for line in lines)


def write_labels(path: str | Path, labels: Labels) -> None:
    """Write atomically (a partial file is never left behind)."""
    from .command_line import atomic_write_text

    atomic_write_text(Path(path), format_labels(labels))


@dataclass(frozen=True)
class Calibration:
    """P0..P3: (3, 4); R0_rect: (3, 3); Tr_velo_to_cam: (3, 4); Tr_imu_to_velo: (3, 4) or None."""

    P0: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    P3: np.ndarray
    R0_rect: np.ndarray
    Tr_velo_to_cam: np.ndarray
    Tr_imu_to_velo: np.ndarray | None = None

    @property
    def K(self) -> np.ndarray:
        """(3, 3) intrinsics of image_2 (``P2[:, :3]``); use ``P2`` itself to project."""
        return self.P2[:, :3]

    def velo_to_rect(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) velodyne points to (N, 3) rectified camera frame: ``R0_rect @ Tr_velo_to_cam``."""
        homogeneous = np.concatenate([points[:, :3], np.ones((points.shape[0], 1))], axis=1)
        return (self.R0_rect @ (self.Tr_velo_to_cam @ homogeneous.T)).T

    def project_rect(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) rectified camera points to (N, 2) image_2 pixels through the full P2."""
        homogeneous = np.concatenate([points, np.ones((points.shape[0], 1))], axis=1) @ self.P2.T
        return homogeneous[:, :2] / homogeneous[:, 2:3]


def parse_calibration(text: str, path: str = "<string>") -> Calibration:
    values: dict = {}
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        key, sep, rest = line.partition(":")
        key = key.strip()
        if not sep:
            raise KittiFormatError(f"{path}:{number}: expected 'KEY: values', got {line[:40]!r}")
        if key not in _CALIB_SHAPES:
            continue
        shape = _CALIB_SHAPES[key]
        tokens = rest.split()
        if len(tokens) != shape[0] * shape[1]:
            raise KittiFormatError(f"{path}:{number}: {key} needs {shape[0] * shape[1]} numbers, got {len(tokens)}")
        values[key] = np.array([_number(t, path, number, key) for t in tokens]).reshape(shape)
    aliases = {"R_rect": "R0_rect", "Tr_velo_cam": "Tr_velo_to_cam", "Tr_imu_velo": "Tr_imu_to_velo"}
    for old, new in aliases.items():
        if old in values:
            values.setdefault(new, values.pop(old))
    missing = [k for k in ("P0", "P1", "P2", "P3", "R0_rect", "Tr_velo_to_cam") if k not in values]
    if missing:
        raise KittiFormatError(f"{path}: missing calibration entries {', '.join(missing)}")
    return Calibration(**values)


def read_calibration(path: str | Path) -> Calibration:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise KittiFormatError(f"{path}: cannot read calibration file ({error.strerror})") from None
    return parse_calibration(text, str(path))


def format_calibration(calib: Calibration) -> str:
    rows = [
        ("P0", calib.P0),
        ("P1", calib.P1),
        ("P2", calib.P2),
        ("P3", calib.P3),
        ("R0_rect", calib.R0_rect),
        ("Tr_velo_to_cam", calib.Tr_velo_to_cam),
    ]
    if calib.Tr_imu_to_velo is not None:
        rows.append(("Tr_imu_to_velo", calib.Tr_imu_to_velo))
    return "".join(f"{k}: " + " ".join(f"{v:.12e}" for v in m.reshape(-1)) + "\n" for k, m in rows)


def box_corners(dimensions: np.ndarray, location: np.ndarray, rotation_y: np.ndarray) -> np.ndarray:
    """(N, 3) h w l, (N, 3) bottom centres, (N,) ry -> (N, 8, 3) corners in the camera frame.

    Corners 0-3 are the bottom face (y = location y), 4-7 the top (y - h).
    """
    h, w, length = dimensions[:, 0:1], dimensions[:, 1:2], dimensions[:, 2:3]
    x = np.concatenate([length, length, -length, -length, length, length, -length, -length], axis=1) / 2
    z = np.concatenate([w, -w, -w, w, w, -w, -w, w], axis=1) / 2
    y = np.concatenate([np.zeros_like(h)] * 4 + [-h] * 4, axis=1)
    c, s = np.cos(rotation_y)[:, None], np.sin(rotation_y)[:, None]
    # Rotation about camera y by ry: the length axis (local x) goes to (cos ry, 0, -sin ry).
    corners_x = c * x + s * z
    corners_z = -s * x + c * z
    return np.stack([corners_x, y, corners_z], axis=-1) + location[:, None, :]


def projected_boxes(labels: Labels, calib: Calibration) -> np.ndarray:
    """(N, 4) x1 y1 x2 y2: the image_2 bounds of each label's 3D box corners (through P2)."""
    corners = box_corners(labels.dimensions, labels.location, labels.rotation_y)  # (N, 8, 3)
    uv = calib.project_rect(corners.reshape(-1, 3)).reshape(-1, 8, 2)
    return np.concatenate([uv.min(1), uv.max(1)], axis=1)


def frame_key(frame_id: str) -> str:
    """The key under which a frame id names its frame: a number by its value (``000123``,
    ``123`` and ``0000000123`` name frame 123), any other name as it is.

    Example:
        >>> frame_key("000123"), frame_key("0000000123"), frame_key("cam0_7")
        ('123', '123', 'cam0_7')
    """
    return str(int(frame_id)) if frame_id.isdigit() else frame_id


def read_frame_ids(path: str | Path) -> list[str]:
    """A split file (one frame id a line) to its ids, as given and in order: KITTI's six digits
    (``000123``), KITTI raw's ten, or any name of letters, digits, ``_``, ``-`` and ``.`` (the
    frame's files are ``<id>.png``, ``<id>.txt``, ...). An id listed twice is an error: it would
    be fitted twice and counted twice by the evaluation."""
    import re

    ids: list[str] = []
    first: dict[str, tuple[int, str]] = {}  # a frame number is one frame however it is spelt
    for number, line in enumerate(Path(path).read_text().splitlines(), start=1):
        frame_id = line.strip()
        if not frame_id:
            continue
        if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", frame_id):
            raise KittiFormatError(f"{path}:{number}: a frame id is letters, digits, '_', '-' or '.', got {frame_id!r}")
        key = frame_key(frame_id)
        if key in first:
            line_number, spelt = first[key]
            also = "" if spelt == frame_id else f", as {spelt}"
            raise KittiFormatError(
                f"{path}:{number}: frame id {frame_id} is listed twice (first at line {line_number}{also})"
            )
        first[key] = (number, frame_id)
        ids.append(frame_id)
    return ids


def label_files(folder: str | Path) -> dict[str, Path]:
    """``{frame_id: path}`` for every ``*.txt`` in ``folder``."""
    return {p.stem: p for p in sorted(Path(folder).glob("*.txt"))}
