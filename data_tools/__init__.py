"""monodr.data_tools: KITTI formats, offscreen rendering (and, to come, synthetic data)."""

from .kitti import (
    Calibration,
    KittiFormatError,
    Labels,
    box_corners,
    format_labels,
    parse_labels,
    read_calibration,
    read_labels,
    write_labels,
)

__all__ = [
    "Calibration",
    "KittiFormatError",
    "Labels",
    "box_corners",
    "format_labels",
    "parse_labels",
    "read_calibration",
    "read_labels",
    "write_labels",
]
