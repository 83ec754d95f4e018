"""The learning-rate schedule shared by ``train-prior`` and ``fit-kitti``: constant, then a half
cosine over the last steps."""

from __future__ import annotations

import math


def cosine_decay(step: int, total_steps: int, decay_steps: int, learning_rate: float, final_rate: float) -> float:
    """The learning rate of step ``step`` (0-based) of ``total_steps``: ``learning_rate`` until the
    last ``decay_steps`` steps, then a half cosine down to ``final_rate`` (reached at step
    ``total_steps``). ``decay_steps`` 0 keeps the rate constant; more than ``total_steps`` starts
    the cosine before step 0, part way down.

    >>> [round(cosine_decay(s, 100, 40, 1e-3, 0.0), 6) for s in (0, 60, 80, 100)]
    [0.001, 0.001, 0.0005, 0.0]
    """
    start = total_steps - decay_steps
    if decay_steps <= 0 or step < start:
        return learning_rate
    progress = min(1.0, (step - start) / decay_steps)
    return final_rate + (learning_rate - final_rate) * 0.5 * (1 + math.cos(math.pi * progress))
