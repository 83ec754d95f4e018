import pytest
import torch

from fit.adam import Adam


def _pair(seed):
    generator = torch.Generator().manual_seed(seed)
    shapes = [(5, 2), (5,), (5, 8), (3, 3, 4)]
    ours = [torch.randn(s, generator=generator).requires_grad_(True) for s in shapes]
    theirs = [p.detach().clone().requires_grad_(True) for p in ours]
    return ours, theirs


def test_steps_are_torch_adams_bit_for_bit():
    # The slow reference: torch.optim.Adam's default CPU path, with the fitter's betas and a
    # learning rate that changes every step, as the fitter's schedule does.
    ours, theirs = _pair(0)
    adam = Adam(ours, lr=0.03, betas=(0.5, 0.9))
    reference = torch.optim.Adam(theirs, lr=0.03, betas=(0.5, 0.9))
    for step in range(25):
        rate = 0.03 * (1 - step / 25)
        for params in (ours, theirs):
            loss = sum(((p - 0.3) ** 2 * (k + 1)).sum() + p.sin().sum() for k, p in enumerate(params))
            loss.backward()
        adam.step(rate)
        for group in reference.param_groups:
            group["lr"] = rate
        reference.step()
        adam.zero_grad()
        reference.zero_grad(set_to_none=True)
        for a, b in zip(ours, theirs):
            assert torch.equal(a, b)
    assert adam.lr == pytest.approx(0.03 / 25) and adam.steps == 25


def test_a_tensor_without_gradient_is_left_alone():
    ours, _ = _pair(1)
    adam = Adam(ours, lr=0.1)
    start = [p.detach().clone() for p in ours]
    ours[0].sum().backward()
    adam.step()
    assert not torch.equal(ours[0], start[0])
    assert all(torch.equal(p, s) for p, s in zip(ours[1:], start[1:]))
    adam.zero_grad()
    adam.step()  # no gradients at all: nothing moves, the step count stays
    assert adam.steps == 1 and all(p.grad is None for p in ours)


def test_bad_arguments():
    with pytest.raises(ValueError, match=r"params\[0\] must be a leaf tensor with requires_grad=True, got Tensor"):
        Adam([torch.zeros(2)], lr=0.1)
    with pytest.raises(ValueError, match=r"betas must be two values in \[0, 1\), got \(0.5, 1.0\)"):
        Adam([torch.zeros(2, requires_grad=True)], lr=0.1, betas=(0.5, 1.0))
    with pytest.raises(ValueError, match="lr must be >= 0, got -1"):
        Adam([torch.zeros(2, requires_grad=True)], lr=-1)
