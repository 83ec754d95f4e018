"""Baseline: a dense soft rasteriser (every pixel against every face, chunked over faces).

This is the brute-force formulation of SoftRas-style rendering that the issue compares with:
probability maps ``sigmoid(-d / sigma)`` of the signed distance of every pixel to every face,
aggregated as ``1 - prod(1 - p)`` for the silhouette and a softmax over inverse depth for
colour and depth. Chunks are checkpointed so memory stays bounded during backward.
"""

from __future__ import annotations

import torch
from torch.utils.checkpoint import checkpoint


def _chunk(uv, z, colours, pu, pv, sigma, gamma):
    a, b, c = uv[:, :, 0], uv[:, :, 1], uv[:, :, 2]  # (B, Fc, 2)

    def cross(p, q, x, y):
        return (q[..., 0:1] - p[..., 0:1]) * (y - p[..., 1:2]) - (q[..., 1:2] - p[..., 1:2]) * (x - p[..., 0:1])

    area = cross(a, b, c[..., 0:1], c[..., 1:2])
    w0 = cross(b, c, pu, pv) / area
    w1 = cross(c, a, pu, pv) / area
    w2 = 1 - w0 - w1
    inside = (w0 > 0) & (w1 > 0) & (w2 > 0)

    def seg(p, q):
        d = q - p
        t = (
            ((pu - p[..., 0:1]) * d[..., 0:1] + (pv - p[..., 1:2]) * d[..., 1:2])
            / (d * d).sum(-1, keepdim=True).clamp(min=1e-9)
        ).clamp(0, 1)
        return (pu - p[..., 0:1] - t * d[..., 0:1]) ** 2 + (pv - p[..., 1:2] - t * d[..., 1:2]) ** 2

    dist = torch.sqrt(torch.minimum(torch.minimum(seg(a, b), seg(b, c)), seg(c, a)) + 1e-12)
    signed = torch.where(inside, -dist, dist)
    prob = torch.sigmoid(-signed / sigma)
    inv_z = w0.clamp(0, 1) / z[:, :, 0:1] + w1.clamp(0, 1) / z[:, :, 1:2] + w2.clamp(0, 1) / z[:, :, 2:3]
    logit = inv_z * gamma + torch.log(prob + 1e-9)
    log_keep = torch.log1p(-prob.clamp(max=1 - 1e-6)).sum(1)
    m = logit.amax(1, keepdim=True)
    weight = torch.exp(logit - m)
    return (
        log_keep,
        m.squeeze(1),
        weight.sum(1),
        (weight[..., None] * colours[:, :, None]).sum(1),
        (weight / inv_z.clamp(min=1e-6)).sum(1),
    )


def dense_soft_render(verts, faces, K, image_size, face_colours, sigma=0.5, gamma=50.0, chunk=256):
    """verts (B, V, 3), faces (F, 3), K (B, 3, 3), face_colours (B, F, 3) -> (rgb, alpha, depth)."""
    height, width = image_size
    h = verts @ K.transpose(1, 2)
    uv = h[..., :2] / h[..., 2:3]
    tri_uv = uv[:, faces]  # (B, F, 3, 2)
    tri_z = verts[..., 2][:, faces]
    pv, pu = torch.meshgrid(
        torch.arange(height, dtype=verts.dtype), torch.arange(width, dtype=verts.dtype), indexing="ij"
    )
    pu, pv = pu.reshape(1, 1, -1), pv.reshape(1, 1, -1)
    log_keep = 0
    parts = []
    for start in range(0, faces.shape[0], chunk):
        sl = slice(start, start + chunk)
        parts.append(
            checkpoint(
                _chunk, tri_uv[:, sl], tri_z[:, sl], face_colours[:, sl], pu, pv, sigma, gamma, use_reentrant=False
            )
        )
    log_keep = sum(p[0] for p in parts)
    m = torch.stack([p[1] for p in parts]).amax(0)
    scale = [torch.exp(p[1] - m) for p in parts]
    norm = sum(s * p[2] for s, p in zip(scale, parts))
    rgb = sum(s[..., None] * p[3] for s, p in zip(scale, parts)) / norm[..., None]
    depth = sum(s * p[4] for s, p in zip(scale, parts)) / norm
    alpha = 1 - torch.exp(log_keep)
    shape = (verts.shape[0], height, width)
    return rgb.reshape(*shape, 3), alpha.reshape(shape), depth.reshape(shape)
