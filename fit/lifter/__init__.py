"""monodr.fit.lifter: a network that gives each detection's 3D box at once, trained on fit-kitti's boxes.

``net`` is the network and its inputs, ``examples`` turns fit-kitti runs into training examples,
``training`` is the flat training loop, ``lift`` applies it to a frame (``lift-kitti``, and the
fit's start with ``lifter``). May import data_tools, prior, fit.parameters, fit.records,
fit.evidence, fit.cues and fit.report.
"""

from data_tools.lazy import lazy_names

# Each public name and its home module, imported on first use (``data_tools.lazy``).
_HOMES = {
    "LifterConfig": "fit.lifter.net",
    "LifterInputs": "fit.lifter.net",
    "LifterNet": "fit.lifter.net",
    "Lifted": "fit.lifter.net",
    "crop_and_scalars": "fit.lifter.net",
    "load_lifter": "fit.lifter.net",
    "save_lifter": "fit.lifter.net",
    "Examples": "fit.lifter.examples",
    "Target": "fit.lifter.examples",
    "run_examples": "fit.lifter.examples",
    "lift_detections": "fit.lifter.lift",
    "lift_frame": "fit.lifter.lift",
    "lifter_net": "fit.lifter.lift",
    "LifterTrainConfig": "fit.lifter.training",
    "train": "fit.lifter.training",
}
__all__ = list(_HOMES)
__getattr__ = lazy_names(__name__, _HOMES)
