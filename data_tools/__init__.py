"""monodr.data_tools: KITTI formats, car meshes (ShapeNet / Gazebo readers, procedural cars),
offscreen rendering with pyrender on OSMesa, synthetic KITTI frames and their noise models."""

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
