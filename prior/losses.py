"""Training losses of the prior: silhouette IoU, masked colour L1, Laplacian smoothness.

All are pure functions of channels-last buffers; each returns a scalar mean over the batch.
"""

from __future__ import annotations

from typing import Sequence

import torch

from .render.checks import check_tensor


def soft_iou(alpha: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """(B,) soft IoU of ``alpha`` and ``target``, both (B, H, W) float in [0, 1].

    >>> soft_iou(torch.ones(1, 2, 2), torch.ones(1, 2, 2))
    tensor([1.])
    """
    intersection = (alpha * target).sum(dim=(1, 2))
    union = (alpha + target - alpha * target).sum(dim=(1, 2)).clamp(min=1e-6)
    return intersection / union


def hard_iou(alpha: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """(B,) IoU of the silhouettes ``alpha > 0.5`` and ``target > 0.5``, both (B, H, W): the metric."""
    a, t = alpha > 0.5, target > 0.5
    return (a & t).sum((1, 2)).float() / (a | t).sum((1, 2)).clamp(min=1).float()


def silhouette_iou_loss(alpha: torch.Tensor, target: torch.Tensor, scales: Sequence[int] = (1,)) -> torch.Tensor:
    """Mean over images (and scales) of 1 - soft IoU.

    alpha, target: (B, H, W) float in [0, 1]. scales: average-pooling factors; the loss at
    factor s compares the images pooled s x s (coarser scales see a blurred overlap, which
    gives gradients across larger misalignments). H and W must divide by every scale.

    >>> a = torch.ones(1, 2, 2)
    >>> silhouette_iou_loss(a, a)
    tensor(0.)
    """
    sizes = check_tensor(alpha, "alpha", ("B", "H", "W"), floating=True)
    check_tensor(target, "target", ("B", "H", "W"), sizes, floating=True)
    losses = []
    for scale in scales:
        if int(scale) != scale or scale < 1 or sizes["H"] % scale or sizes["W"] % scale:
            raise ValueError(f"scales must be positive ints dividing ({sizes['H']}, {sizes['W']}), got {scale}")
        a, t = alpha, target
        if scale > 1:
            a = torch.nn.functional.avg_pool2d(a[:, None], scale)[:, 0]
            t = torch.nn.functional.avg_pool2d(t[:, None], scale)[:, 0]
        losses.append(1 - soft_iou(a, t))
    return torch.stack(losses).mean()


def masked_l1(rgb: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean absolute colour difference over the pixels of ``mask``, averaged over images.

    rgb, target: (B, H, W, C) float. mask: (B, H, W) float weights in [0, 1], no gradient
    taken. An image with an empty mask contributes 0.
    """
    sizes = check_tensor(rgb, "rgb", ("B", "H", "W", "C"), floating=True)
    check_tensor(target, "target", ("B", "H", "W", sizes["C"]), sizes, floating=True)
    check_tensor(mask, "mask", ("B", "H", "W"), sizes, floating=True)
    weight = mask.detach()[..., None]
    per_image = ((rgb - target).abs() * weight).sum(dim=(1, 2, 3)) / (weight.sum(dim=(1, 2, 3)) * sizes["C"]).clamp(
        min=1e-6
    )
    return per_image.mean()


def mesh_edges(faces: torch.Tensor) -> torch.Tensor:
    """(E, 2) int64 unique undirected edges of a triangle mesh ``faces (F, 3)``, smaller id first."""
    check_tensor(faces, "faces", ("F", 3), floating=False)
    pairs = torch.cat([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    pairs = torch.sort(pairs, dim=1).values
    return torch.unique(pairs, dim=0)


def laplacian_loss(verts: torch.Tensor, edges: torch.Tensor) -> torch.Tensor:
    """Mean squared length of the uniform Laplacian (vertex minus the mean of its neighbours).

    verts: (B, V, 3) float. edges: (E, 2) int64 from ``mesh_edges``.
    """
    sizes = check_tensor(verts, "verts", ("B", "V", 3), floating=True)
    check_tensor(edges, "edges", ("E", 2), floating=False)
    num_verts = sizes["V"]
    both = torch.cat([edges, edges.flip(1)])  # (2E, 2): each edge seen from both ends
    degree = torch.zeros(num_verts, dtype=verts.dtype, device=verts.device).index_add_(
        0, both[:, 0], torch.ones(both.shape[0], dtype=verts.dtype, device=verts.device)
    )
    neighbour_sum = torch.zeros_like(verts).index_add_(1, both[:, 0], verts[:, both[:, 1]])
    laplacian = verts - neighbour_sum / degree.clamp(min=1)[None, :, None]
    return laplacian.pow(2).sum(dim=2).mean()


def face_pairs(faces: torch.Tensor) -> torch.Tensor:
    """(P, 2) int64 pairs of faces that share an edge, each pair once."""
    from .render.rasterize import face_neighbours

    neighbours = face_neighbours(faces)  # (F, 3), -1 on open borders
    own = torch.arange(faces.shape[0], device=faces.device)[:, None].expand_as(neighbours)
    pairs = torch.stack([own.reshape(-1), neighbours.reshape(-1)], dim=1)
    return pairs[(pairs[:, 1] >= 0) & (pairs[:, 0] < pairs[:, 1])]


def normal_consistency_loss(verts: torch.Tensor, faces: torch.Tensor, pairs: torch.Tensor) -> torch.Tensor:
    """Mean of 1 - cos(angle between the normals) over adjacent face pairs.

    Zero for a plane, 1 for a right-angle fold, 2 for a face folded back onto its neighbour:
    it keeps the deformed surface from crumpling into front- and back-facing wrinkles (which
    a silhouette loss alone does not see, and which make every wrinkle a silhouette edge).
    verts: (B, V, 3) float; faces: (F, 3) int64; pairs: (P, 2) from ``face_pairs``.
    """
    check_tensor(verts, "verts", ("B", "V", 3), floating=True)
    check_tensor(pairs, "pairs", ("P", 2), floating=False)
    corners = verts[:, faces]  # (B, F, 3, 3)
    normals = torch.linalg.cross(corners[:, :, 1] - corners[:, :, 0], corners[:, :, 2] - corners[:, :, 0])
    normals = normals / normals.norm(dim=2, keepdim=True).clamp(min=1e-12)
    cosine = (normals[:, pairs[:, 0]] * normals[:, pairs[:, 1]]).sum(dim=2)
    return (1 - cosine).mean()
