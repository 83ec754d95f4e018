"""The rasteriser's recompute step as compiled CPU loops (numba) with a hand-written backward.

After the selection (``selection_kernels``) has chosen, without gradients, the front face of
every covered pixel and the nearest silhouette edge of every pixel near one, ``rasterize``
recomputes what was selected differentiably: barycentrics and depth from each covered face's
weight planes, the signed distance to each chosen edge, and the surface point on the edge for
uncovered pixels. Written in PyTorch that is some hundred and fifty small operators forward and
as many backward a call, and on the CPU their dispatch, not their arithmetic, is the cost.
``recompute`` does the same arithmetic in two loops, forward and backward, as one
``torch.autograd.Function``: the forward evaluates exactly the formulas of ``rasterize``'s
PyTorch path (which stays the reference and the CUDA path), and the backward is their chain
rule written out. ``tests/prior/test_selection_kernels.py`` holds values and gradients against
the PyTorch path, and ``tests/prior/test_rasterize.py`` runs ``gradcheck`` in float64 on it.
Each image of the batch is one thread's (``threads.match_torch_threads``): an image's pixels
reach only its own vertices, so the sums keep one thread's order and its bits.

The formulas, per covered pixel (x, y) of a face with corners (u_k, v_k, z_k), k = 0, 1, 2:
with E_k = (u_{k+1} - x)(v_{k-1} - y) - (v_{k+1} - y)(u_{k-1} - x) (twice the signed area of
the sub-triangle opposite corner k) and A = E_0 + E_1 + E_2 (twice the face's area), the
perspective-correct weights are w_k = E_k / (z_k A); depth = 1 / (w_0 + w_1 + w_2) and
bary_k = w_k * depth. Per edge pixel with edge corners s, e: t = clamp(((p - s) . (e - s)) /
|e - s|^2, 0, 1), signed distance +-sqrt(|p - s - t (e - s)|^2 + 1e-12) (positive where
covered), and for an uncovered pixel the surface point's barycentric on e is
s' = (t / z_e) / ((1 - t) / z_s + t / z_e).
"""

from __future__ import annotations

import numba
import numpy as np
import torch

from .threads import match_torch_threads


@numba.njit(cache=True, nogil=True)
def planes(corners, box):
    """(3 c / a / b, 3 corners, Nf) weight planes of faces relative to their box corners, in
    ``corners``' dtype (``rasterize._weight_planes``, the same arithmetic). corners: (3 u / v /
    z, 3 corners, Nf); box: (4, Nf) float32 first / last column, first / last row."""
    dtype = corners.dtype.type
    count = corners.shape[2]
    weights = np.empty((3, 3, count), corners.dtype)
    du = np.empty(3, corners.dtype)
    dv = np.empty(3, corners.dtype)
    coef = np.empty(3, corners.dtype)
    for row in range(count):
        origin_u, origin_v = dtype(box[0, row]), dtype(box[2, row])
        for k in range(3):
            du[k] = corners[0, k, row] - origin_u
            dv[k] = corners[1, k, row] - origin_v
        for k in range(3):
            nxt, prv = (k + 1) % 3, (k + 2) % 3
            coef[k] = du[nxt] * dv[prv] - dv[nxt] * du[prv]
        twice_area = (coef[0] + coef[1]) + coef[2]
        degenerate = abs(twice_area) <= 1e-12
        for k in range(3):
            nxt, prv = (k + 1) % 3, (k + 2) % 3
            scale = dtype(0.0) if degenerate else dtype(1.0) / (corners[2, k, row] * twice_area)
            weights[0, k, row] = dtype(-1.0) if degenerate else coef[k] * scale
            weights[1, k, row] = (dv[nxt] - dv[prv]) * scale
            weights[2, k, row] = (du[prv] - du[nxt]) * scale
    return weights


@numba.njit(cache=True, nogil=True)
def surface_point(weights, row, x, y, bary):
    """A covered pixel at (x, y) from its face's box corner: ``bary`` (3,) = its barycentrics in
    face ``row`` of ``weights`` (``planes``); returns its depth."""
    for k in range(3):
        bary[k] = (weights[0, k, row] + weights[1, k, row] * x) + weights[2, k, row] * y
    depth = bary.dtype.type(1.0) / ((bary[0] + bary[1]) + bary[2])
    for k in range(3):
        bary[k] = bary[k] * depth
    return depth


@numba.njit(cache=True, nogil=True)
def edge_point(su, sv, sz, eu, ev, ez, px, py, covered, slot, bary):
    """The signed distance (pixels, positive where ``covered``) from the pixel centre (px, py)
    to the edge from corner ``slot`` (su, sv, sz: pixel position and depth) to the next (eu, ev,
    ez); for an uncovered pixel ``bary`` (3,) becomes the perspective-correct barycentrics of
    the edge's nearest point (``covered``: left as it is)."""
    dtype = bary.dtype.type
    zero, one = dtype(0.0), dtype(1.0)
    du, dv = eu - su, ev - sv
    from_u, from_v = px - su, py - sv
    t = (from_u * du + from_v * dv) / max(du * du + dv * dv, dtype(1e-20))
    t = min(max(t, zero), one)
    off_u, off_v = from_u - t * du, from_v - t * dv
    distance = np.sqrt(off_u * off_u + off_v * off_v + dtype(1e-12))
    if covered:
        return distance
    w_end = t / ez
    s = w_end / ((one - t) / sz + w_end)
    bary[0], bary[1], bary[2] = zero, zero, zero
    bary[slot] = one - s
    bary[(slot + 1) % 3] = s
    return -distance


@numba.njit(cache=True, nogil=True)
def _forward_pixels(proj_t, picked, weights, num_faces, height, width, covered_range, edge_range, outputs):
    """Write the covered pixels ``covered_range`` and edge pixels ``edge_range`` ((first, last)
    positions in their lists) into ``outputs`` (face index, bary, depth, signed distance);
    ``picked`` as in ``_forward``."""
    global_faces, face_ids, box, covered_pixel, covered_row, edge_pixel, edge_face, edge_slot, edge_covered = picked
    face_index, bary, depth, signed = outputs
    dtype = proj_t.dtype.type
    point = np.empty(3, proj_t.dtype)
    for i in range(covered_range[0], covered_range[1]):
        pixel, row = covered_pixel[i], covered_row[i]
        x = dtype(pixel % width) - dtype(box[0, row])
        y = dtype((pixel // width) % height) - dtype(box[2, row])
        depth[pixel] = surface_point(weights, row, x, y, point)
        face_index[pixel] = face_ids[row] % num_faces
        bary[0, pixel], bary[1, pixel], bary[2, pixel] = point[0], point[1], point[2]
    for i in range(edge_range[0], edge_range[1]):
        pixel, flat, slot = edge_pixel[i], edge_face[i], edge_slot[i]
        start, end = global_faces[slot, flat], global_faces[(slot + 1) % 3, flat]
        signed[pixel] = edge_point(
            proj_t[0, start],
            proj_t[1, start],
            proj_t[2, start],
            proj_t[0, end],
            proj_t[1, end],
            proj_t[2, end],
            dtype(pixel % width),
            dtype((pixel // width) % height),
            edge_covered[i],
            slot,
            point,
        )
        if not edge_covered[i]:
            bary[0, pixel], bary[1, pixel], bary[2, pixel] = point[0], point[1], point[2]
            face_index[pixel] = flat % num_faces


@numba.njit(cache=True, nogil=True)
def _image_ranges(pixels, batch, image_pixels):
    """(B, 2) first and last (exclusive) position of each image's entries in ``pixels`` (ascending)."""
    bounds = np.searchsorted(pixels, np.arange(batch + 1) * image_pixels)
    ranges = np.empty((batch, 2), np.int64)
    ranges[:, 0], ranges[:, 1] = bounds[:-1], bounds[1:]
    return ranges


@numba.njit(cache=True, nogil=True, parallel=True)
def _forward(proj_t, picked, weights, covered_image, num_faces, height, width, background_depth):
    """picked: (global_faces, face_ids, box, covered_pixel, covered_row, edge_pixel, edge_face,
    edge_slot, edge_covered), the faces and the selection (``recompute``); weights: (3, 3, Nf)
    the candidates' planes (``rasterize._weight_planes``), as values. Each image's pixels are
    written by one thread."""
    covered_pixel, edge_pixel = picked[3], picked[5]
    num_pixels = covered_image.shape[0]
    batch = num_pixels // (height * width)
    face_index = np.full(num_pixels, -1, np.int64)
    bary = np.zeros((3, num_pixels), proj_t.dtype)
    depth = np.full(num_pixels, background_depth, proj_t.dtype)
    signed = np.empty(num_pixels, proj_t.dtype)
    for pixel in range(num_pixels):
        signed[pixel] = np.inf if covered_image[pixel] else -np.inf
    covered_ranges = _image_ranges(covered_pixel, batch, height * width)
    edge_ranges = _image_ranges(edge_pixel, batch, height * width)
    outputs = (face_index, bary, depth, signed)
    for image in numba.prange(batch):
        _forward_pixels(
            proj_t, picked, weights, num_faces, height, width, covered_ranges[image], edge_ranges[image], outputs
        )
    return face_index, bary, depth, signed


@numba.njit(cache=True, nogil=True, parallel=True)
def _backward(proj_t, picked, height, width, grad_bary, grad_depth, grad_signed):
    """The chain rule of ``_forward`` (module docstring), accumulated in float64. An image's
    pixels reach only its own vertices, so each image is one thread's, summed in pixel order."""
    global_faces, face_ids, box, covered_pixel, covered_row, edge_pixel, edge_face, edge_slot, edge_covered = picked
    grad = np.zeros(proj_t.shape, np.float64)
    batch = grad_depth.shape[0] // (height * width)
    covered_ranges = _image_ranges(covered_pixel, batch, height * width)
    edge_ranges = _image_ranges(edge_pixel, batch, height * width)
    for image in numba.prange(batch):
        _covered_backward(
            proj_t,
            global_faces,
            face_ids,
            box,
            covered_pixel,
            covered_row,
            covered_ranges[image],
            height,
            width,
            grad_bary,
            grad_depth,
            grad,
        )
        _edge_backward(
            proj_t,
            global_faces,
            edge_pixel,
            edge_face,
            edge_slot,
            edge_covered,
            edge_ranges[image],
            height,
            width,
            grad_bary,
            grad_signed,
            grad,
        )
    return grad


@numba.njit(cache=True, nogil=True)
def _covered_backward(
    proj_t, global_faces, face_ids, box, covered_pixel, covered_row, span, height, width, grad_bary, grad_depth, grad
):
    """Covered pixels ``span`` ((first, last) positions)' barycentrics and depth, back to
    ``grad`` (3, B*V) of their faces' corners."""
    vertex = np.empty(3, np.int64)
    U = np.empty(3, np.float64)
    V = np.empty(3, np.float64)
    du = np.empty(3, np.float64)
    dv = np.empty(3, np.float64)
    z = np.empty(3, np.float64)
    E = np.empty(3, np.float64)
    w = np.empty(3, np.float64)
    for i in range(span[0], span[1]):
        pixel, row = covered_pixel[i], covered_row[i]
        flat = face_ids[row]
        x = np.float64(pixel % width)
        y = np.float64((pixel // width) % height)
        origin_u, origin_v = np.float64(box[0, row]), np.float64(box[2, row])
        for k in range(3):
            vertex[k] = global_faces[k, flat]
            u = np.float64(proj_t[0, vertex[k]])
            v = np.float64(proj_t[1, vertex[k]])
            z[k] = proj_t[2, vertex[k]]
            U[k], V[k] = u - x, v - y
            du[k], dv[k] = u - origin_u, v - origin_v
        area = 0.0
        for k in range(3):
            nxt, prv = (k + 1) % 3, (k + 2) % 3
            E[k] = U[nxt] * V[prv] - V[nxt] * U[prv]
            area += du[nxt] * dv[prv] - dv[nxt] * du[prv]
        if abs(area) <= 1e-12:
            continue  # a degenerate face covers nothing and passes no gradient
        total = 0.0
        for k in range(3):
            w[k] = E[k] / (z[k] * area)
            total += w[k]
        d = 1.0 / total
        gb_dot = 0.0
        for k in range(3):
            gb_dot += grad_bary[k, pixel] * w[k] * d
        g_area = 0.0
        for k in range(3):
            g_w = d * (grad_bary[k, pixel] - gb_dot) - grad_depth[pixel] * d * d
            g_e = g_w / (z[k] * area)
            grad[2, vertex[k]] -= g_w * w[k] / z[k]
            g_area -= g_w * w[k] / area
            nxt, prv = (k + 1) % 3, (k + 2) % 3
            # E_k = U_{k+1} V_{k-1} - V_{k+1} U_{k-1}
            grad[0, vertex[nxt]] += g_e * V[prv]
            grad[1, vertex[prv]] += g_e * U[nxt]
            grad[1, vertex[nxt]] -= g_e * U[prv]
            grad[0, vertex[prv]] -= g_e * V[nxt]
        for k in range(3):
            nxt, prv = (k + 1) % 3, (k + 2) % 3
            grad[0, vertex[nxt]] += g_area * dv[prv]
            grad[1, vertex[prv]] += g_area * du[nxt]
            grad[1, vertex[nxt]] -= g_area * du[prv]
            grad[0, vertex[prv]] -= g_area * dv[nxt]


@numba.njit(cache=True, nogil=True)
def _edge_backward(
    proj_t,
    global_faces,
    edge_pixel,
    edge_face,
    edge_slot,
    edge_covered,
    span,
    height,
    width,
    grad_bary,
    grad_signed,
    grad,
):
    """Edge pixels ``span``' signed distances (and uncovered ones' barycentrics), back to ``grad``."""
    for i in range(span[0], span[1]):
        pixel, flat, slot = edge_pixel[i], edge_face[i], edge_slot[i]
        nxt = (slot + 1) % 3
        start, end = global_faces[slot, flat], global_faces[nxt, flat]
        su, sv, sz = np.float64(proj_t[0, start]), np.float64(proj_t[1, start]), np.float64(proj_t[2, start])
        eu, ev, ez = np.float64(proj_t[0, end]), np.float64(proj_t[1, end]), np.float64(proj_t[2, end])
        ddu, ddv = eu - su, ev - sv
        fu = np.float64(pixel % width) - su
        fv = np.float64((pixel // width) % height) - sv
        length_sq = ddu * ddu + ddv * ddv
        clamped_length = max(length_sq, 1e-20)
        numerator = fu * ddu + fv * ddv
        t_raw = numerator / clamped_length
        t = min(max(t_raw, 0.0), 1.0)
        off_u, off_v = fu - t * ddu, fv - t * ddv
        distance = np.sqrt(off_u * off_u + off_v * off_v + 1e-12)
        g_dist = grad_signed[pixel] if edge_covered[i] else -grad_signed[pixel]
        g_ou, g_ov = g_dist * off_u / distance, g_dist * off_v / distance
        g_fu, g_fv = g_ou, g_ov
        g_t = -(g_ou * ddu + g_ov * ddv)
        g_du, g_dv = -t * g_ou, -t * g_ov
        g_sz = g_ez = 0.0
        if not edge_covered[i]:
            g_s = grad_bary[nxt, pixel] - grad_bary[slot, pixel]
            p, q = t / ez, (1.0 - t) / sz
            g_p = g_s * q / ((p + q) * (p + q))
            g_q = -g_s * p / ((p + q) * (p + q))
            g_t += g_p / ez - g_q / sz
            g_ez = -g_p * t / (ez * ez)
            g_sz = -g_q * (1.0 - t) / (sz * sz)
        if 0.0 <= t_raw <= 1.0:  # clamp passes the gradient on [0, 1], ends included
            g_n = g_t / clamped_length
            g_fu += g_n * ddu
            g_fv += g_n * ddv
            g_du += g_n * fu
            g_dv += g_n * fv
            if length_sq >= 1e-20:
                g_length = -g_t * numerator / (clamped_length * clamped_length)
                g_du += 2.0 * ddu * g_length
                g_dv += 2.0 * ddv * g_length
        grad[0, start] -= g_fu + g_du
        grad[1, start] -= g_fv + g_dv
        grad[0, end] += g_du
        grad[1, end] += g_dv
        grad[2, start] += g_sz
        grad[2, end] += g_ez


class _Recompute(torch.autograd.Function):
    """proj_t (3, B*V) -> face index (B*H*W,) (not differentiable), bary (3, B*H*W), depth
    (B*H*W,), signed distance (B*H*W,)."""

    @staticmethod
    def forward(
        ctx, proj_t, global_faces, face_ids, box, weights, selection, num_faces, height, width, background_depth
    ):
        arrays = (
            global_faces.contiguous().numpy(),
            face_ids.contiguous().numpy(),
            box.contiguous().numpy(),
            selection.covered_pixel.contiguous().numpy(),
            selection.covered_row.contiguous().numpy(),
            selection.edge_pixel.contiguous().numpy(),
            selection.edge_face.contiguous().numpy(),
            selection.edge_slot.contiguous().numpy(),
            selection.edge_covered.contiguous().numpy(),
        )
        values = proj_t.detach().contiguous().numpy()
        covered = selection.covered_image.contiguous().numpy()
        planes_of = weights.detach().to(proj_t.dtype).contiguous().numpy()
        match_torch_threads()
        face_index, bary, depth, signed = _forward(
            values, arrays, planes_of, covered, num_faces, height, width, values.dtype.type(background_depth)
        )
        ctx.arrays, ctx.values, ctx.size, ctx.pixels = arrays, values, (height, width), covered.shape[0]
        face_index = torch.from_numpy(face_index)
        ctx.mark_non_differentiable(face_index)
        return face_index, torch.from_numpy(bary), torch.from_numpy(depth), torch.from_numpy(signed)

    @staticmethod
    def backward(ctx, _, grad_bary, grad_depth, grad_signed):
        values, pixels = ctx.values, ctx.pixels

        def array(grad, shape):
            return np.zeros(shape, values.dtype) if grad is None else grad.detach().contiguous().numpy()

        match_torch_threads()
        grad = _backward(
            values,
            ctx.arrays,
            *ctx.size,
            array(grad_bary, (3, pixels)),
            array(grad_depth, (pixels,)),
            array(grad_signed, (pixels,)),
        )
        return torch.from_numpy(grad.astype(values.dtype)), *([None] * 9)


def recompute(
    proj_t, global_faces, face_ids, box, weights, selection, num_faces: int, height: int, width: int, background_depth
):
    """(face index (B*H*W,) int64 local to each mesh, -1 for none; and, differentiable, bary
    (3, B*H*W), depth (B*H*W,), signed distance (B*H*W,)) of a selection, in the dtype of
    ``proj_t`` (3, B*V) (u, v, z rows; CPU); ``global_faces`` (3, B*F), ``face_ids`` (Nf,),
    ``box`` (4, Nf), their planes ``weights`` (3, 3, Nf; values only, the backward differentiates
    them from ``proj_t``) and ``selection`` as in ``rasterize``. Gradients flow to ``proj_t``
    only."""
    return _Recompute.apply(
        proj_t, global_faces, face_ids, box, weights, selection, num_faces, height, width, background_depth
    )
