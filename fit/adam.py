"""``Adam``: the fitter's optimiser, torch.optim.Adam's arithmetic over a handful of leaf tensors.

Why not ``torch.optim.Adam`` itself: building the first ``torch.optim`` optimiser of a process
imports ``torch._dynamo`` (about two seconds of a process's start-up on two cores, for a fit
that never compiles), and its per-tensor step costs a few dozen small dispatches a step. This
class does the same element-wise operations in the same order as torch's default CPU path (the
single-tensor ``_single_tensor_adam``: ``lerp_`` for the first moment, ``mul_``/``addcmul_``
for the second, ``addcdiv_`` with Python-float bias corrections), through ``torch._foreach_*``
calls, so its steps are bit-for-bit those of ``torch.optim.Adam(params, lr, betas, eps)``
(``tests/fit/test_adam.py`` holds them side by side). No weight decay, amsgrad or maximize:
the fit uses none of them.
"""

from __future__ import annotations

from typing import Sequence

import torch


class Adam:
    """Adam over ``params`` (leaf tensors with ``requires_grad``, any shapes, one device).

    ``step(lr)`` applies one update with learning rate ``lr`` (default: ``self.lr``, which it
    then keeps) to every tensor that has a gradient; ``zero_grad()`` drops the gradients.
    ``moments`` holds the first and second moment buffers, one per tensor, zero at the start.

    Example:
        >>> x = torch.tensor([1.0, -2.0], requires_grad=True)
        >>> adam = Adam([x], lr=0.1)
        >>> (x * x).sum().backward(); adam.step()
        >>> [round(v, 4) for v in x.tolist()]  # the first step moves every coordinate by lr
        [0.9, -1.9]
    """

    def __init__(self, params: Sequence[torch.Tensor], lr: float, betas: Sequence[float] = (0.9, 0.999), eps=1e-8):
        params = list(params)
        for k, p in enumerate(params):
            if not isinstance(p, torch.Tensor) or not p.is_leaf or not p.requires_grad:
                raise ValueError(f"params[{k}] must be a leaf tensor with requires_grad=True, got {type(p).__name__}")
        if len(betas) != 2 or not all(0.0 <= b < 1.0 for b in betas):
            raise ValueError(f"betas must be two values in [0, 1), got {tuple(betas)}")
        if not lr >= 0.0:
            raise ValueError(f"lr must be >= 0, got {lr}")
        self.params = params
        self.lr, self.betas, self.eps = float(lr), (float(betas[0]), float(betas[1])), float(eps)
        self.steps = 0
        self.moments = ([torch.zeros_like(p) for p in params], [torch.zeros_like(p) for p in params])

    def zero_grad(self) -> None:
        for p in self.params:
            p.grad = None

    @torch.no_grad()
    def step(self, lr: float | None = None) -> None:
        if lr is not None:
            self.lr = float(lr)
        live = [k for k, p in enumerate(self.params) if p.grad is not None]
        if not live:
            return
        self.steps += 1
        params = [self.params[k] for k in live]
        grads = [self.params[k].grad for k in live]
        first = [self.moments[0][k] for k in live]
        second = [self.moments[1][k] for k in live]
        beta1, beta2 = self.betas
        torch._foreach_lerp_(first, grads, 1 - beta1)
        torch._foreach_mul_(second, beta2)
        torch._foreach_addcmul_(second, grads, grads, value=1 - beta2)
        step_size = self.lr / (1 - beta1**self.steps)
        denominators = torch._foreach_sqrt(second)
        torch._foreach_div_(denominators, (1 - beta2**self.steps) ** 0.5)
        torch._foreach_add_(denominators, self.eps)
        torch._foreach_addcdiv_(params, first, denominators, value=-step_size)
