"""A slow, obviously-correct rasteriser: plain Python loops over faces and edges.

It implements the documented definitions of ``prior.render.rasterize`` directly (every pixel against
every face, every pixel against every silhouette edge) and computes the outputs with plain
autograd-friendly formulas, so the fast path can be checked forward and backward.
"""

from __future__ import annotations

import math

import torch


def reference_rasterize(verts, faces, K, image_size, radius, near=0.05):
    height, width = image_size
    batch = verts.shape[0]
    proj_uv = verts @ K.transpose(1, 2)
    proj_uv = proj_uv[..., :2] / proj_uv[..., 2:3]
    z = verts[..., 2]
    cols = torch.arange(width, dtype=verts.dtype).repeat(height)
    rows = torch.arange(height, dtype=verts.dtype).repeat_interleave(width)
    depth_out, signed_out = [], []
    faces_list = faces.tolist()
    edge_owner = {}
    for f, tri in enumerate(faces_list):
        for k in range(3):
            edge_owner.setdefault(tuple(sorted((tri[k], tri[(k + 1) % 3]))), []).append((f, k))
    for b in range(batch):
        uv, zb = proj_uv[b], z[b]

        def area2(a, c, d):
            return (uv[c, 0] - uv[a, 0]) * (uv[d, 1] - uv[a, 1]) - (uv[c, 1] - uv[a, 1]) * (uv[d, 0] - uv[a, 0])

        front = []
        for tri in faces_list:
            alive = all(float(zb[i].detach()) >= near for i in tri)
            front.append(alive and float(area2(*tri).detach()) < 0)
        best_depth = torch.full((height * width,), math.inf, dtype=verts.dtype)
        depth = torch.zeros(height * width, dtype=verts.dtype)
        for f, tri in enumerate(faces_list):
            if not front[f]:
                continue
            a, c, d = tri
            total = area2(a, c, d)
            w = []
            for i, j in ((c, d), (d, a), (a, c)):
                w.append(((uv[i, 0] - cols) * (uv[j, 1] - rows) - (uv[i, 1] - rows) * (uv[j, 0] - cols)) / total)
            inside = (w[0] >= -1e-6) & (w[1] >= -1e-6) & (w[2] >= -1e-6)
            face_depth = 1.0 / (w[0] / zb[a] + w[1] / zb[c] + w[2] / zb[d])
            take = inside & (face_depth.detach() < best_depth)
            best_depth = torch.where(take, face_depth.detach(), best_depth)
            depth = torch.where(take, face_depth, depth)
        covered = torch.isfinite(best_depth)
        cover_img = covered.reshape(height, width)
        signed = torch.where(covered, math.inf, -math.inf).to(verts.dtype)
        best_dist = torch.full((height * width,), math.inf, dtype=verts.dtype)
        for f, tri in enumerate(faces_list):
            if not front[f]:
                continue
            for k in range(3):
                owners = edge_owner[tuple(sorted((tri[k], tri[(k + 1) % 3])))]
                others = [g for g, _ in owners if g != f]
                if others and front[others[0]]:
                    continue
                s, e, o = uv[tri[k]], uv[tri[(k + 1) % 3]], uv[tri[(k + 2) % 3]]
                direction = e - s
                t = (((cols - s[0]) * direction[0] + (rows - s[1]) * direction[1]) / (direction @ direction)).clamp(
                    0, 1
                )
                qx, qy = s[0] + t * direction[0], s[1] + t * direction[1]
                dist = torch.sqrt((cols - qx) ** 2 + (rows - qy) ** 2 + 1e-12)
                normal = torch.stack([direction[1], -direction[0]]) / direction.norm()
                away = torch.sign((qx - o[0]) * normal[0] + (qy - o[1]) * normal[1])
                bx = torch.round(qx + 0.75 * away * normal[0]).long()
                by = torch.round(qy + 0.75 * away * normal[1]).long()
                in_img = (bx >= 0) & (bx < width) & (by >= 0) & (by < height)
                beyond = in_img & cover_img[by.clamp(0, height - 1), bx.clamp(0, width - 1)]
                valid = (dist.detach() < radius) & ~(covered & beyond)
                take = valid & (dist.detach() < best_dist)
                best_dist = torch.where(take, dist.detach(), best_dist)
                signed = torch.where(take, torch.where(covered, dist, -dist), signed)
        depth_out.append(depth.reshape(height, width))
        signed_out.append(signed.reshape(height, width))
    return torch.stack(depth_out), torch.stack(signed_out)
