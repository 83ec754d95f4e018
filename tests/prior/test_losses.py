import pytest
import torch

from prior.losses import laplacian_loss, masked_l1, mesh_edges, silhouette_iou_loss
from prior.render.mesh_template import cube_template


def test_silhouette_iou_known_answers():
    a = torch.zeros(1, 4, 4)
    a[0, :2] = 1  # top half
    b = torch.zeros(1, 4, 4)
    b[0, :, :2] = 1  # left half
    assert float(silhouette_iou_loss(a, a)) == pytest.approx(0.0)
    assert float(silhouette_iou_loss(a, b)) == pytest.approx(1 - 4 / 12)
    # At scale 4 both images pool to one pixel of 0.5.
    assert float(silhouette_iou_loss(a, b, scales=(4,))) == pytest.approx(1 - 0.25 / 0.75)
    with pytest.raises(ValueError, match="scales must be positive ints dividing"):
        silhouette_iou_loss(a, b, scales=(3,))
    with pytest.raises(ValueError, match=r"target must be \(B, H, W\)"):
        silhouette_iou_loss(a, b[0])


def test_silhouette_iou_gradcheck(generator):
    a = torch.rand(2, 4, 4, dtype=torch.float64, generator=generator, requires_grad=True)
    t = torch.rand(2, 4, 4, dtype=torch.float64, generator=generator)
    assert torch.autograd.gradcheck(lambda x: silhouette_iou_loss(x, t, (1, 2)), (a,))


def test_masked_l1_known_answer_and_gradcheck(generator):
    rgb = torch.zeros(1, 2, 2, 3)
    target = torch.ones(1, 2, 2, 3)
    mask = torch.tensor([[[1.0, 0.0], [0.0, 0.0]]])
    target[0, 1, 1] = 5.0  # outside the mask: ignored
    assert float(masked_l1(rgb, target, mask)) == pytest.approx(1.0)
    x = torch.rand(2, 3, 3, 3, dtype=torch.float64, generator=generator, requires_grad=True)
    t = torch.rand(2, 3, 3, 3, dtype=torch.float64, generator=generator)
    m = torch.rand(2, 3, 3, dtype=torch.float64, generator=generator)
    assert torch.autograd.gradcheck(lambda v: masked_l1(v, t, m), (x,))


def test_mesh_edges_and_laplacian():
    template = cube_template()
    edges = mesh_edges(template.faces)
    # A closed triangle mesh has 3F / 2 edges, and Euler's formula V - E + F = 2 holds.
    assert edges.shape == (3 * template.num_faces // 2, 2)
    assert template.num_verts - edges.shape[0] + template.num_faces == 2
    # Flat grid interior: the uniform Laplacian vanishes; a bump makes it positive.
    flat = torch.zeros(1, 3, 3)
    flat_edges = torch.tensor([[0, 1], [1, 2], [0, 2]])
    assert float(laplacian_loss(flat, flat_edges)) == 0.0
    verts = template.verts[None].clone()
    base = float(laplacian_loss(verts, edges))
    verts[0, 100] += 0.2
    assert float(laplacian_loss(verts, edges)) > base
    with pytest.raises(ValueError, match=r"verts must be \(B, V, 3\)"):
        laplacian_loss(template.verts, edges)


def test_laplacian_gradcheck(generator):
    verts = torch.randn(2, 5, 3, dtype=torch.float64, generator=generator, requires_grad=True)
    edges = torch.tensor([[0, 1], [1, 2], [2, 3], [3, 4], [0, 4], [1, 3]])
    assert torch.autograd.gradcheck(lambda v: laplacian_loss(v, edges), (verts,))


def test_hard_iou_known_answer():
    from prior.losses import hard_iou, soft_iou

    a = torch.zeros(2, 4, 4)
    a[:, :2] = 0.9  # top half
    b = torch.zeros(2, 4, 4)
    b[0, :, :2] = 0.6  # left half
    b[1] = a[1]
    assert torch.allclose(hard_iou(a, b), torch.tensor([4 / 12, 1.0]))
    assert torch.allclose(soft_iou(b, b), torch.tensor([0.6 * 0.6 * 8 / (0.84 * 8), 0.81 * 8 / (0.99 * 8)]))
