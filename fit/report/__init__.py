"""monodr.fit.report: what a fit-kitti run leaves behind for a person and for a rerun.

The run folder (manifest, one ``frames/<id>.json`` a frame, errors, summary), the HTML report, and
the pictures (renders over each frame, bird's-eye views, posed glTF scenes).
May import everything in fit but the commands.
"""

from .page import build_report
from .pictures import write_visuals
from .run_folder import frame_done, read_frame_fit, write_frame, write_summary

__all__ = [
    "build_report",
    "write_visuals",
    "frame_done",
    "read_frame_fit",
    "write_frame",
    "write_summary",
]
