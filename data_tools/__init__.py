"""monodr.data_tools: KITTI formats, car meshes (ShapeNet / Gazebo readers, procedural cars),
offscreen rendering with pyrender on OSMesa, synthetic KITTI frames and their noise models,
mask morphology, strict config files and the commands' shared helpers.
The bottom layer: it imports neither prior nor fit.
"""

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
