"""The rasteriser's selection step as compiled CPU loops (numba), for CPU tensors.

``rasterize`` first *selects*, without gradients, the front-most face at each pixel centre and
the nearest silhouette edge near it; then it recomputes the differentiable quantities of what
was selected in plain PyTorch. On the CPU the vectorised selection spends most of its time on
temporaries: every (pixel, edge) pair goes through some thirty tensor operations. The loops
here visit the same pairs once, with the same float32 arithmetic and the same packed keys (so
ties break the same way), and hand back exactly what the PyTorch path (``selection_torch``)
hands back. The PyTorch path stays the reference and the CUDA path;
``RasterSettings(selection=...)`` picks one, and the tests run both against the slow reference.

Keys, as in the PyTorch path: a z-buffer entry is ``bits(inverse depth) << 32 | candidate row``
and the largest wins (0: empty); an edge entry is ``bits(squared distance) << 32 | edge number``
and the smallest wins. Non-negative float32 values order like their bit patterns.
"""

from __future__ import annotations

import numba
import numpy as np
import torch

from .threads import match_torch_threads

_NO_KEY = np.iinfo(np.int64).max
_LOW_BITS = (1 << 32) - 1


@numba.njit(cache=True, nogil=True)
def _cover(weights, tolerance, box, image_of, first, last, height, width, keys):
    """Write the z-buffer keys of candidates ``first`` to ``last`` (exclusive) into ``keys``."""
    value = np.zeros(1, np.float32)
    value_bits = value.view(np.int32)
    for face in range(first, last):
        c0 = weights[0, 0, face] + tolerance[0, face]
        c1 = weights[0, 1, face] + tolerance[1, face]
        c2 = weights[0, 2, face] + tolerance[2, face]
        a0, a1, a2 = weights[1, 0, face], weights[1, 1, face], weights[1, 2, face]
        b0, b1, b2 = weights[2, 0, face], weights[2, 1, face], weights[2, 2, face]
        c_sum = weights[0, 0, face] + weights[0, 1, face] + weights[0, 2, face]
        a_sum = a0 + a1 + a2
        b_sum = b0 + b1 + b2
        col0, col1 = int(box[0, face]), int(box[1, face])
        row0, row1 = int(box[2, face]), int(box[3, face])
        base = image_of[face] * height * width
        for row in range(row0, row1 + 1):
            dv = np.float32(row - row0)
            for col in range(col0, col1 + 1):
                du = np.float32(col - col0)
                if c0 + a0 * du + b0 * dv >= 0 and c1 + a1 * du + b1 * dv >= 0 and c2 + a2 * du + b2 * dv >= 0:
                    value[0] = c_sum + a_sum * du + b_sum * dv
                    key = (np.int64(value_bits[0]) << 32) | face
                    pixel = base + row * width + col
                    if key > keys[pixel]:
                        keys[pixel] = key


@numba.njit(cache=True, nogil=True)
def coverage_keys(weights, tolerance, box, image_of, batch, height, width):
    """weights (3 c/a/b, 3 corners, Nf), tolerance (3, Nf), box (4, Nf) float32; image_of (Nf,)
    int64. Returns the z-buffer keys (B*H*W,) int64."""
    keys = np.zeros(batch * height * width, np.int64)
    _cover(weights, tolerance, box, image_of, 0, weights.shape[2], height, width, keys)
    return keys


@numba.njit(cache=True, nogil=True, parallel=True)
def coverage_keys_by_image(weights, tolerance, box, image_of, batch, height, width):
    """``coverage_keys`` with the images shared out over the threads; ``image_of`` ascending.
    The same keys: each key holds its candidate row, so the largest does not depend on order."""
    keys = np.zeros(batch * height * width, np.int64)
    starts = np.searchsorted(image_of, np.arange(batch + 1))
    for image in numba.prange(batch):
        _cover(weights, tolerance, box, image_of, starts[image], starts[image + 1], height, width, keys)
    return keys


@numba.njit(cache=True, nogil=True)
def _outline(front, facing, neighbour, flat, num_faces, slot):
    """Whether edge ``slot`` of flat face ``flat`` is drawn: a front face's edge whose neighbour
    across is not drawn from the same side."""
    image = flat // num_faces
    across = neighbour[flat - image * num_faces, slot]
    if across < 0:
        return True
    other = image * num_faces + across
    return not (front[other] and facing[other] == facing[flat])


@numba.njit(cache=True, nogil=True)
def _count_edges(front, facing, neighbour, first, last, num_faces):
    """How many edges the flat faces ``first`` to ``last`` (exclusive) draw."""
    count = 0
    for flat in range(first, last):
        if front[flat]:
            for slot in range(3):
                if _outline(front, facing, neighbour, flat, num_faces, slot):
                    count += 1
    return count


@numba.njit(cache=True, nogil=True)
def _edges(seen, first, last, item, num_faces, height, width, radius, radius_sq, found):
    """Write the nearest-edge keys of the edges of flat faces ``first`` to ``last`` (exclusive),
    numbered from ``item`` in face and slot order, into ``found`` (keys, edge_face, edge_slot);
    returns the next number. seen: (u, v, front, facing, neighbour, covered) as ``edge_keys``."""
    u, v, front, facing, neighbour, covered = seen
    keys, edge_face, edge_slot = found
    value = np.zeros(1, np.float32)
    value_bits = value.view(np.int32)
    tiny = np.float32(1e-12)
    zero, one, beyond = np.float32(0.0), np.float32(1.0), np.float32(0.75)
    for flat in range(first, last):
        if not front[flat]:
            continue
        image = flat // num_faces
        for slot in range(3):
            if not _outline(front, facing, neighbour, flat, num_faces, slot):
                continue  # an inner edge: both sides drawn from the same side
            edge_face[item], edge_slot[item] = flat, slot
            nxt, third = (slot + 1) % 3, (slot + 2) % 3
            start_u, start_v = u[slot, flat], v[slot, flat]
            along_u, along_v = u[nxt, flat] - start_u, v[nxt, flat] - start_v
            length_sq = max(along_u * along_u + along_v * along_v, tiny)
            length = np.sqrt(length_sq)
            out_u, out_v = along_v / length, -along_u / length
            side = (start_u - u[third, flat]) * out_u + (start_v - v[third, flat]) * out_v
            if side < 0:
                out_u, out_v = -out_u, -out_v
            inv_length_sq = one / length_sq
            beyond_u, beyond_v = beyond * out_u, beyond * out_v
            end_u, end_v = start_u + along_u, start_v + along_v
            # Clamped as floats, as the PyTorch path does, before any conversion to int.
            col0 = int(min(max(np.ceil(min(start_u, end_u) - radius), 0.0), width))
            col1 = int(min(max(np.floor(max(start_u, end_u) + radius), -1.0), width - 1.0))
            row0 = int(min(max(np.ceil(min(start_v, end_v) - radius), 0.0), height))
            row1 = int(min(max(np.floor(max(start_v, end_v) + radius), -1.0), height - 1.0))
            base = image * height * width
            for row in range(row0, row1 + 1):
                dv = np.float32(row) - start_v
                for col in range(col0, col1 + 1):
                    du = np.float32(col) - start_u
                    t = min(max((du * along_u + dv * along_v) * inv_length_sq, zero), one)
                    off_u, off_v = du - t * along_u, dv - t * along_v
                    distance_sq = off_u * off_u + off_v * off_v
                    if not distance_sq < radius_sq:
                        continue
                    pixel = base + row * width + col
                    if covered[pixel]:
                        far_u = int(np.rint(np.float32(col) - off_u + beyond_u))
                        far_v = int(np.rint(np.float32(row) - off_v + beyond_v))
                        if 0 <= far_u < width and 0 <= far_v < height and covered[base + far_v * width + far_u]:
                            continue  # hidden: the far side of the edge is covered too
                    value[0] = distance_sq
                    key = (np.int64(value_bits[0]) << 32) | item
                    if key < keys[pixel]:
                        keys[pixel] = key
            item += 1
    return item


@numba.njit(cache=True, nogil=True)
def edge_keys(u, v, front, facing, neighbour, covered, batch, num_faces, height, width, radius, radius_sq):
    """u, v (3 corners, B*F) float32; front, facing (B*F,) bool; neighbour (F, 3) int64;
    covered (B*H*W,) bool. Returns the nearest-edge keys (B*H*W,) int64 and, per edge number,
    its flat face (B*F) and slot."""
    keys = np.full(batch * height * width, _NO_KEY, np.int64)
    edge_face = np.empty(batch * num_faces * 3, np.int64)
    edge_slot = np.empty(batch * num_faces * 3, np.int64)
    seen, found = (u, v, front, facing, neighbour, covered), (keys, edge_face, edge_slot)
    count = _edges(seen, 0, batch * num_faces, 0, num_faces, height, width, radius, radius_sq, found)
    return keys, edge_face[:count], edge_slot[:count]


@numba.njit(cache=True, nogil=True, parallel=True)
def edge_keys_by_image(u, v, front, facing, neighbour, covered, batch, num_faces, height, width, radius, radius_sq):
    """``edge_keys`` with the images shared out over the threads: each image's edges are counted
    first, so every edge keeps its number, and with it every key."""
    counts = np.zeros(batch + 1, np.int64)
    for image in numba.prange(batch):
        counts[image + 1] = _count_edges(
            front, facing, neighbour, image * num_faces, (image + 1) * num_faces, num_faces
        )
    offsets = np.cumsum(counts)
    keys = np.full(batch * height * width, _NO_KEY, np.int64)
    edge_face = np.empty(offsets[batch], np.int64)
    edge_slot = np.empty(offsets[batch], np.int64)
    seen, found = (u, v, front, facing, neighbour, covered), (keys, edge_face, edge_slot)
    for image in numba.prange(batch):
        first, last = image * num_faces, (image + 1) * num_faces
        _edges(seen, first, last, offsets[image], num_faces, height, width, radius, radius_sq, found)
    return keys, edge_face, edge_slot


def coverage(
    weights: torch.Tensor,
    tolerance: torch.Tensor,
    box: torch.Tensor,
    image_of: torch.Tensor,
    batch: int,
    height: int,
    width: int,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Front-most covering candidate per pixel centre (the ``_coverage`` contract).

    weights: (3, 3, Nf) float32 planes; tolerance: (3, Nf) float32; box: (4, Nf) float32 pixel
    centres (first / last column, first / last row), inside the image; image_of: (Nf,) int64.
    Returns covered image (B*H*W,) bool, covered pixels (Nc,) int64 ascending and their
    candidate rows (Nc,) int64.
    """
    match_torch_threads()
    keys = torch.from_numpy(
        coverage_keys_by_image(
            weights.contiguous().numpy(),
            tolerance.contiguous().numpy(),
            box.contiguous().numpy(),
            image_of.contiguous().numpy(),
            batch,
            height,
            width,
        )
    )
    covered_image = keys > 0
    covered_pixel = torch.nonzero(covered_image).squeeze(1)
    return covered_image, covered_pixel, keys.index_select(0, covered_pixel) & _LOW_BITS


def nearest_edges(
    u: torch.Tensor,
    v: torch.Tensor,
    front: torch.Tensor,
    facing: torch.Tensor,
    neighbour: torch.Tensor,
    covered_image: torch.Tensor,
    batch: int,
    height: int,
    width: int,
    radius: float,
):
    """Nearest visible silhouette edge within ``radius`` of each pixel centre (the
    ``_nearest_edges`` contract): (pixels (Ne,), flat faces (Ne,), slots (Ne,)) int64, or None.

    u, v: (3 corners, B*F) float32 pixel positions; front, facing: (B*F,) bool; neighbour:
    (F, 3) int64 from ``face_neighbours``; covered_image: (B*H*W,) bool.
    """
    if radius <= 0:
        return None
    match_torch_threads()
    keys, edge_face, edge_slot = edge_keys_by_image(
        u.contiguous().numpy(),
        v.contiguous().numpy(),
        front.contiguous().numpy(),
        facing.contiguous().numpy(),
        neighbour.contiguous().numpy(),
        covered_image.contiguous().numpy(),
        batch,
        neighbour.shape[0],
        height,
        width,
        np.float32(radius),
        np.float32(radius * radius),
    )
    if edge_face.shape[0] == 0:
        return None
    keys = torch.from_numpy(keys)
    edge_pixel = torch.nonzero(keys != _NO_KEY).squeeze(1)
    edge = keys.index_select(0, edge_pixel) & _LOW_BITS
    return (
        edge_pixel,
        torch.from_numpy(edge_face).index_select(0, edge),
        torch.from_numpy(edge_slot).index_select(0, edge),
    )
