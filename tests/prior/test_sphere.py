import math

import pytest
import torch

from prior.sphere import normalize, sample_sphere, slerp, sphere_regularizer


def test_normalize_known_answer_and_bad_input():
    assert torch.allclose(normalize(torch.tensor([[3.0, 4.0], [0.0, -2.0]])), torch.tensor([[0.6, 0.8], [0.0, -1.0]]))
    with pytest.raises(ValueError, match=r"latents must be \(B, D\), got \(3\)"):
        normalize(torch.zeros(3))


def test_normalize_gradcheck():
    x = torch.randn(3, 5, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(normalize, (x,))


def test_sample_sphere_is_unit_and_uniform(generator):
    points = sample_sphere(20000, 8, generator)
    assert points.shape == (20000, 8)
    assert torch.allclose(points.norm(dim=1), torch.ones(20000), atol=1e-5)
    # Uniform on the sphere: zero mean and covariance I / D.
    assert points.mean(0).abs().max() < 0.02
    assert torch.allclose(points.T @ points / 20000, torch.eye(8) / 8, atol=0.01)
    with pytest.raises(ValueError, match="dim must be an int >= 2"):
        sample_sphere(4, 1)


def test_slerp_endpoints_midpoint_and_norm():
    a, b = torch.tensor([1.0, 0.0, 0.0]), torch.tensor([0.0, 1.0, 0.0])
    path = slerp(a, b, torch.linspace(0, 1, 5))
    assert torch.allclose(path[0], a, atol=1e-6) and torch.allclose(path[-1], b, atol=1e-6)
    assert torch.allclose(path.norm(dim=1), torch.ones(5), atol=1e-6)
    assert torch.allclose(path[2], torch.tensor([1.0, 1.0, 0.0]) / math.sqrt(2), atol=1e-6)
    # Equal angular steps along the great circle.
    angles = torch.arccos((path[:-1] * path[1:]).sum(1).clamp(-1, 1))
    assert torch.allclose(angles, torch.full((4,), math.pi / 8), atol=1e-5)
    with pytest.raises(ValueError, match="antipodal"):
        slerp(a, -a, torch.tensor([0.5]))


def _regularizer_reference(latents, samples):
    total = 0.0
    for s in samples:
        total = total + min((s - z).abs().sum() for z in latents)
    return total / len(samples)


def test_sphere_regularizer_matches_loop_reference(generator):
    latents = normalize(torch.randn(7, 8, generator=generator))
    samples = sample_sphere(30, 8, generator)
    assert torch.allclose(sphere_regularizer(latents, samples), _regularizer_reference(latents, samples), atol=1e-5)
    # Known answer: samples that are latents cost nothing.
    assert float(sphere_regularizer(latents, latents)) == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(ValueError, match=r"samples must be \(N, D\) with D=8"):
        sphere_regularizer(latents, torch.zeros(4, 3))


def test_sphere_regularizer_gradcheck_and_gradient_direction(generator):
    latents = torch.randn(4, 3, dtype=torch.float64, generator=generator, requires_grad=True)
    samples = torch.randn(6, 3, dtype=torch.float64, generator=generator)
    assert torch.autograd.gradcheck(sphere_regularizer, (latents, samples))
    # One latent far from every sample moves towards them.
    z = torch.tensor([[1.0, 0.0]], requires_grad=True)
    sphere_regularizer(z, torch.tensor([[0.0, 1.0]])).backward()
    assert z.grad[0, 0] > 0 and z.grad[0, 1] < 0
