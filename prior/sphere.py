"""The unit hypersphere the shape and texture latents live on: projection, sampling, slerp, L_h.

Latents are (B, D) float, D = 8 by default; every function here works for any D >= 2.
"""

from __future__ import annotations

import torch

from .render.checks import check_tensor

_EPS = 1e-12


def normalize(latents: torch.Tensor) -> torch.Tensor:
    """Project latents onto the unit sphere.

    latents: (B, D) float, any norm > 0. Returns (B, D), unit L2 norm, same dtype.

    >>> normalize(torch.tensor([[3.0, 4.0]]))
    tensor([[0.6000, 0.8000]])
    """
    check_tensor(latents, "latents", ("B", "D"), floating=True)
    return latents / latents.norm(dim=1, keepdim=True).clamp(min=_EPS)


def sample_sphere(
    count: int,
    dim: int,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str = "cpu",
) -> torch.Tensor:
    """``count`` points drawn uniformly on the unit sphere in R^dim: (count, dim).

    Normalised Gaussians are uniform on the sphere (the Gaussian is rotation invariant).
    """
    if int(count) != count or count < 0:
        raise ValueError(f"count must be an int >= 0, got {count!r}")
    if int(dim) != dim or dim < 2:
        raise ValueError(f"dim must be an int >= 2, got {dim!r}")
    points = torch.randn(int(count), int(dim), generator=generator, dtype=dtype)
    return normalize(points).to(device) if count else points.to(device)


def slerp(start: torch.Tensor, end: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Points along the great circle from ``start`` to ``end``.

    start, end: (D,) float, unit norm. t: (N,) float, 0 gives start and 1 gives end.
    Returns (N, D), unit norm. Antipodal endpoints have no unique great circle: error.

    >>> slerp(torch.tensor([1.0, 0.0]), torch.tensor([0.0, 1.0]), torch.tensor([0.5]))
    tensor([[0.7071, 0.7071]])
    """
    sizes = check_tensor(start, "start", ("D",), floating=True)
    check_tensor(end, "end", ("D",), sizes, floating=True)
    check_tensor(t, "t", ("N",), floating=True)
    start, end = start / start.norm().clamp(min=_EPS), end / end.norm().clamp(min=_EPS)
    cosine = torch.dot(start, end).clamp(-1.0, 1.0)
    if float(cosine) < -1.0 + 1e-6:
        raise ValueError("start and end must not be antipodal: the great circle between them is not unique")
    angle = torch.arccos(cosine)
    if float(angle) < 1e-6:
        return start.expand(t.shape[0], -1).clone()
    weights_start = torch.sin((1 - t) * angle) / torch.sin(angle)
    weights_end = torch.sin(t * angle) / torch.sin(angle)
    return weights_start[:, None] * start + weights_end[:, None] * end


def sphere_regularizer(latents: torch.Tensor, samples: torch.Tensor) -> torch.Tensor:
    """The paper's hypersphere sampling loss L_h for one latent space.

    For each of the N_b uniform samples on the sphere, the L1 distance to its nearest latent of
    the batch, averaged over the samples. It pulls the batch's latents towards every part of
    the sphere, so that any point of the sphere decodes to a plausible car.

    latents: (B, D) float, unit norm (the encoder's outputs). samples: (N, D) float, unit norm.
    Returns a scalar tensor. "Nearest" is by the same L1 distance.

    >>> z = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    >>> sphere_regularizer(z, torch.tensor([[1.0, 0.0], [-1.0, 0.0]]))
    tensor(1.)
    """
    sizes = check_tensor(latents, "latents", ("B", "D"), floating=True)
    check_tensor(samples, "samples", ("N", "D"), sizes, floating=True)
    if sizes["B"] == 0 or samples.shape[0] == 0:
        raise ValueError(
            f"latents and samples must be non-empty, got {tuple(latents.shape)} and {tuple(samples.shape)}"
        )
    distances = torch.cdist(samples, latents, p=1)  # (N, B)
    return distances.min(dim=1).values.mean()
