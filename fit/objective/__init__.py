"""monodr.fit.objective: what the fit minimises and how it chooses between hypotheses.

The loss terms (one registry, ``TERMS``), L_hull, the rotation hypotheses and their margins, the
compiled CPU scoring kernel, and the confidence written as each box's score.
May import data_tools, prior and fit.parameters; nothing else of fit.
"""

from data_tools.lazy import lazy_names

# Each public name and its home module, imported on first use (``data_tools.lazy``).
_HOMES = {
    "confidence": "fit.objective.confidence",
    "protrusion": "fit.objective.confidence",
    "HullPoints": "fit.objective.hull",
    "hull_loss": "fit.objective.hull",
    "choose_turned": "fit.objective.hypotheses",
    "heading_margin": "fit.objective.hypotheses",
    "hypothesis_angles": "fit.objective.hypotheses",
    "TERMS": "fit.objective.losses",
    "Comparison": "fit.objective.losses",
    "weighted_total": "fit.objective.losses",
    "image_terms": "fit.objective.scoring_kernels",
}
__all__ = list(_HOMES)
__getattr__ = lazy_names(__name__, _HOMES)
