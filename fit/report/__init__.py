"""monodr.fit.report: what a fit-kitti run leaves behind for a person and for a rerun.

The run folder (manifest, one ``frames/<id>.json`` a frame, errors, summary), the HTML report, and
the pictures (renders over each frame, bird's-eye views, posed glTF scenes).
May import everything in fit but the commands.
"""

from data_tools.lazy import lazy_names

# Each public name and its home module, imported on first use (``data_tools.lazy``).
_HOMES = {
    "build_report": "fit.report.page",
    "write_visuals": "fit.report.pictures",
    "frame_done": "fit.report.run_folder",
    "read_frame_fit": "fit.report.run_folder",
    "write_frame": "fit.report.run_folder",
    "write_summary": "fit.report.run_folder",
}
__all__ = list(_HOMES)
__getattr__ = lazy_names(__name__, _HOMES)
