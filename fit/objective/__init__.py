"""monodr.fit.objective: what the fit minimises and how it chooses between hypotheses.

The loss terms (one registry, ``TERMS``), L_hull, the rotation hypotheses and their margins, the
compiled CPU scoring kernel, and the confidence written as each box's score.
May import data_tools, prior and fit.parameters; nothing else of fit.
"""

from .confidence import confidence, protrusion
from .hull import hull_loss, HullPoints
from .hypotheses import choose_turned, heading_margin, hypothesis_angles
from .losses import Comparison, TERMS, weighted_total
from .scoring_kernels import image_terms

__all__ = [
    "confidence",
    "protrusion",
    "HullPoints",
    "hull_loss",
    "choose_turned",
    "heading_margin",
    "hypothesis_angles",
    "TERMS",
    "Comparison",
    "weighted_total",
    "image_terms",
]
