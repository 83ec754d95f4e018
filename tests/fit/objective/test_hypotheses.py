"""Rotation hypotheses: their angles, the heading margin and the two-decision choice."""

import math

import pytest
import torch

from fit.config import FitConfig
from fit.objective.hypotheses import choose_turned, heading_margin, hypothesis_angles


def test_hypothesis_angles_wrap_and_reject_unknown_names():
    angles = hypothesis_angles(torch.tensor([3.0]), ["h", "h+15", "h+180"], torch.tensor([0.0]))
    assert angles[0, 1] == pytest.approx(3.0 + math.radians(15) - 2 * math.pi, abs=1e-5)
    assert angles[0, 2] == pytest.approx(3.0 - math.pi, abs=1e-5)
    with pytest.raises(ValueError, match=r"unknown hypothesis 'h\+90'"):
        hypothesis_angles(torch.tensor([0.0]), ["h", "h+90"], torch.tensor([0.0]))


def test_the_side_is_chosen_by_the_turn_scores_and_the_angle_by_the_scores():
    angles = torch.tensor([[0.0, 0.2, math.pi, math.pi - 0.2], [1.0, 1.2, 1.0 + math.pi, 1.0 - math.pi / 2 - 0.1]])
    alpha = torch.tensor([0.0, 1.0])
    # Car 0: the loss prefers the turned pose (0.1) but the image terms keep the car facing as
    # it does; on that side the loss picks h+0.2. Car 1: the image terms turn it round, and the
    # loss picks among the turned hypotheses (columns 2 and 3, just beyond 90 degrees).
    scores = torch.tensor([[0.3, 0.2, 0.1, 0.15], [0.1, 0.2, 0.5, 0.4]])
    turn_scores = torch.tensor([[0.3, 0.25, 0.4, 0.5], [0.3, 0.3, 0.2, 0.1]])
    best, margin = choose_turned(scores, turn_scores, angles, alpha)
    assert best.tolist() == [1, 3]
    assert margin.tolist() == pytest.approx([0.15, 0.2])
    # With the scores as their own turn scores it is the plain argmin and the heading margin.
    plain, plain_margin = choose_turned(scores, scores, angles, alpha)
    assert torch.equal(plain, scores.argmin(1))
    assert plain_margin.tolist() == pytest.approx(heading_margin(scores, angles, plain).tolist())


def test_choose_turned_rejects_mismatched_shapes():
    with pytest.raises(ValueError, match=r"turn_scores must be \(B, K\) with K=3"):
        choose_turned(torch.zeros(2, 3), torch.zeros(2, 4), torch.zeros(2, 3), torch.zeros(2))


def test_turn_scorer_image_needs_the_loss_scorer():
    assert FitConfig(turn_scorer="image").turn_scorer == "image"
    with pytest.raises(ValueError, match="turn_scorer: image needs scorer: loss, got scorer: ssim"):
        FitConfig(turn_scorer="image", scorer="ssim")
    with pytest.raises(ValueError, match="turn_scorer must be one of loss, image"):
        FitConfig(turn_scorer="depth")
