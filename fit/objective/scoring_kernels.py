"""The hypothesis pass's render and image terms in one compiled loop (numba, CPU, no gradients).

Scoring the rotation hypotheses renders every car in every hypothesis each step without
gradients and keeps only three numbers a render: L_p, L_m and L_d (``fit.objective.losses``). Done with
``render_mesh`` and the loss functions, that is some four hundred small tensor operations a
step, and on two cores the fit's time goes to dispatching operations far more than to
arithmetic. ``image_terms`` does the same work as one call: it finds the candidate faces, runs
the renderer's own selection loops (``prior.render.selection_kernels``: the same z-buffer and
silhouette-edge keys, so the same face wins each pixel), recomputes each selected pixel's
barycentrics, depth and signed edge distance with the renderer's float32 formulas, samples the
texture bilinearly, composites over black and sums the three terms per render.

Its contract is ``render_mesh`` (closed, single-sided meshes, a black background) followed by
``pixel_loss``, ``mask_loss`` and ``depth_term`` (absolute, centred or both): the differentiable
path stays the reference, and ``tests/fit/objective/test_scoring_kernels.py`` holds the two side by side.
Sums run in float64, so the terms agree with the reference's float32 reductions to rounding.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import torch

from prior.render.camera import pixels_and_depth
from prior.render.checks import check_tensor
from prior.render.recompute_kernels import edge_point, planes, surface_point
from prior.render.selection_kernels import coverage_keys, edge_keys
from prior.render.threads import match_torch_threads

from fit.objective.losses import CENTRED_SHARES

_LOW_BITS = (1 << 32) - 1
_NO_KEY = np.iinfo(np.int64).max


@numba.njit(cache=True, nogil=True)
def _candidates(proj, faces, orientation, height, width, near):
    """proj (R, V, 3) float32 u, v, z; faces (F, 3); orientation (R,) float32. The renderer's
    ``_candidates`` (float32, the same formulas) and ``recompute_kernels.planes``: corner u, v, z
    (3, R*F), front and facing (R*F,), and for the faces whose box holds pixel centres their
    flat ids, boxes (4, Nf), planes (3, 3, Nf) and tolerances (3, Nf)."""
    rows, num_faces = proj.shape[0], faces.shape[0]
    total = rows * num_faces
    u = np.empty((3, total), np.float32)
    v = np.empty((3, total), np.float32)
    z = np.empty((3, total), np.float32)
    front = np.zeros(total, np.bool_)
    facing = np.zeros(total, np.bool_)
    ids = np.empty(total, np.int64)
    boxes = np.empty((4, total), np.float32)
    count = 0
    for flat in range(total):
        image = flat // num_faces
        face = flat - image * num_faces
        for k in range(3):
            corner = faces[face, k]
            u[k, flat] = proj[image, corner, 0]
            v[k, flat] = proj[image, corner, 1]
            z[k, flat] = proj[image, corner, 2]
        area = (u[1, flat] - u[0, flat]) * (v[2, flat] - v[0, flat]) - (v[1, flat] - v[0, flat]) * (
            u[2, flat] - u[0, flat]
        )
        alive = min(z[0, flat], z[1, flat], z[2, flat]) >= near
        facing[flat] = area * orientation[image] < 0
        front[flat] = alive and facing[flat]
        col0 = max(np.ceil(min(u[0, flat], u[1, flat], u[2, flat])), np.float32(0.0))
        col1 = min(np.floor(max(u[0, flat], u[1, flat], u[2, flat])), np.float32(width - 1))
        row0 = max(np.ceil(min(v[0, flat], v[1, flat], v[2, flat])), np.float32(0.0))
        row1 = min(np.floor(max(v[0, flat], v[1, flat], v[2, flat])), np.float32(height - 1))
        if front[flat] and col1 >= col0 and row1 >= row0 and abs(area) > 1e-12:
            ids[count] = flat
            boxes[0, count], boxes[1, count], boxes[2, count], boxes[3, count] = col0, col1, row0, row1
            count += 1
    boxes = boxes[:, :count].copy()
    corners = np.empty((3, 3, count), np.float32)
    tolerance = np.empty((3, count), np.float32)
    image_of = np.empty(count, np.int64)
    one, millionth = np.float32(1.0), np.float32(1e-6)
    for row in range(count):
        flat = ids[row]
        image_of[row] = flat // num_faces
        for k in range(3):
            corners[0, k, row], corners[1, k, row], corners[2, k, row] = u[k, flat], v[k, flat], z[k, flat]
            tolerance[k, row] = (one / z[k, flat]) * millionth
    weights = planes(corners, boxes)
    return u, v, z, front, facing, ids[:count], boxes, weights, tolerance, image_of


@numba.njit(cache=True, nogil=True)
def _texel(textures, car, tile, uu, vv, out):
    """``out`` (3,) = bilinear RGB at (u, v) of one tile, clamped to the border texel centres
    (``prior.render.shading.sample_texture``'s lookup)."""
    size = textures.shape[2]
    half = np.float32(0.5) / np.float32(size)
    uu = min(max(uu, half), np.float32(1.0) - half)
    vv = min(max(vv, half), np.float32(1.0) - half)
    x = uu * size - np.float32(0.5)
    y = vv * size - np.float32(0.5)
    x0, y0 = int(np.floor(x)), int(np.floor(y))
    fx, fy = x - x0, y - y0
    x1, y1 = min(x0 + 1, size - 1), min(y0 + 1, size - 1)
    for c in range(3):
        top = textures[car, tile, y0, x0, c] * (1 - fx) + textures[car, tile, y0, x1, c] * fx
        bottom = textures[car, tile, y1, x0, c] * (1 - fx) + textures[car, tile, y1, x1, c] * fx
        out[c] = top * (1 - fy) + bottom * fy


@numba.njit(cache=True, nogil=True)
def _surface_colour(face_uvs, face_tiles, textures, car, face, bary, colour):
    """``colour`` (3,) = the texture at the surface point ``bary`` of ``face``."""
    uu = (face_uvs[face, 0, 0] * bary[0] + face_uvs[face, 1, 0] * bary[1]) + face_uvs[face, 2, 0] * bary[2]
    vv = (face_uvs[face, 0, 1] * bary[0] + face_uvs[face, 1, 1] * bary[1]) + face_uvs[face, 2, 1] * bary[2]
    _texel(textures, car, face_tiles[face], uu, vv, colour)


@numba.njit(cache=True, nogil=True)
def _render_terms(proj, orientation, car, scene):
    """One render: proj (1, V, 3) and orientation (1,) of the render, ``car`` the car it shows,
    ``scene`` what every render shares (``_image_terms``). Returns its (L_p, L_m, L_d).
    Selecting one render alone keeps each pixel's winner: keys break ties by candidate order,
    and a render's candidates keep their order."""
    faces, neighbour, face_uvs, face_tiles, textures, observed_rgb, foreground, observed_depth = scene[:8]
    height, width, near, radius, sigma, centred_share = scene[8:]
    num_faces = faces.shape[0]
    u, v, z, front, facing, ids, boxes, weights, tolerance, image_of = _candidates(
        proj, faces, orientation, height, width, near
    )
    keys = coverage_keys(weights, tolerance, boxes, image_of, 1, height, width)
    covered = keys > 0
    edges = np.full(height * width, _NO_KEY, np.int64)
    edge_face = np.empty(0, np.int64)
    edge_slot = np.empty(0, np.int64)
    if radius > 0:
        edges, edge_face, edge_slot = edge_keys(
            u, v, front, facing, neighbour, covered, 1, num_faces, height, width, radius, radius * radius
        )
    bary = np.empty(3, np.float32)
    colour = np.empty(3, np.float32)
    zero, one = np.float32(0.0), np.float32(1.0)
    colour_sum = 0.0
    intersection = 0.0
    union = 0.0
    depth_sum = 0.0
    depth_count = 0
    compared = np.empty((2, height * width), np.float32)  # rendered and observed depth of the compared pixels
    for pixel_row in range(height):
        for col in range(width):
            pixel = pixel_row * width + col
            fg = foreground[car, pixel_row, col]
            if not covered[pixel] and edges[pixel] == _NO_KEY:
                union += fg  # alpha 0: the composite is the observed colour, no depth
                continue
            face = -1
            depth = zero
            signed = np.float32(np.inf) if covered[pixel] else np.float32(-np.inf)
            if covered[pixel]:
                row = keys[pixel] & _LOW_BITS
                x = np.float32(col) - boxes[0, row]
                y = np.float32(pixel_row) - boxes[2, row]
                depth = surface_point(weights, row, x, y, bary)
                face = ids[row]
            if edges[pixel] != _NO_KEY:
                item = edges[pixel] & _LOW_BITS
                flat, slot = edge_face[item], edge_slot[item]
                nxt = (slot + 1) % 3
                signed = edge_point(
                    u[slot, flat],
                    v[slot, flat],
                    z[slot, flat],
                    u[nxt, flat],
                    v[nxt, flat],
                    z[nxt, flat],
                    np.float32(col),
                    np.float32(pixel_row),
                    covered[pixel],
                    slot,
                    bary,
                )
                if not covered[pixel]:
                    face = flat
            alpha = one if signed == np.inf else one / (one + np.exp(-(signed / sigma)))
            intersection += alpha * fg
            union += alpha + fg - alpha * fg
            colour[0], colour[1], colour[2] = zero, zero, zero
            if face >= 0 and alpha > 0:
                _surface_colour(face_uvs, face_tiles, textures, car, face, bary, colour)
            for c in range(3):
                seen = observed_rgb[car, pixel_row, col, c]
                colour_sum += abs((colour[c] * alpha + (one - alpha) * seen) - seen)
            seen_depth = observed_depth[car, pixel_row, col]
            if fg > 0.5 and depth > 0 and seen_depth > 0:
                depth_sum += abs(depth - seen_depth)
                compared[0, depth_count], compared[1, depth_count] = depth, seen_depth
                depth_count += 1
    return (
        np.float32(colour_sum / (height * width * 3)),
        np.float32(1.0 - intersection / max(union, 1e-6)),
        np.float32(_depth_term(depth_sum, compared[:, :depth_count], centred_share)),
    )


@numba.njit(cache=True, nogil=True)
def _depth_term(absolute_sum, compared, centred_share):
    """L_d from the absolute sum and the compared pixels (2, n): (1 - share) of the absolute
    mean plus ``centred_share`` of the mean with each side less its lower median (torch's
    ``nanmedian``, as ``fit.objective.losses.depth_loss(centred=True)``)."""
    count = compared.shape[1]
    absolute = absolute_sum / max(count, 1)
    if centred_share == 0 or count == 0:
        return absolute
    middle = (count - 1) // 2
    rendered_centre = np.sort(compared[0])[middle]
    observed_centre = np.sort(compared[1])[middle]
    centred_sum = 0.0
    for i in range(count):
        centred_sum += abs((compared[0, i] - rendered_centre) - (compared[1, i] - observed_centre))
    return (1.0 - centred_share) * absolute + centred_share * (centred_sum / count)


@numba.njit(cache=True, nogil=True, parallel=True)
def _image_terms(proj, orientation, car_of, scene):
    """Every render's terms. ``scene``: (faces, neighbour, face_uvs, face_tiles, textures,
    observed_rgb, foreground, observed_depth, height, width, near, radius, sigma, centred_share), shared by
    the renders; they are independent, so they share out over the threads."""
    rows = proj.shape[0]
    pixel_term = np.zeros(rows, np.float32)
    mask_term = np.zeros(rows, np.float32)
    depth_term = np.zeros(rows, np.float32)
    for image in numba.prange(rows):
        pixel_term[image], mask_term[image], depth_term[image] = _render_terms(
            proj[image : image + 1], orientation[image : image + 1], car_of[image], scene
        )
    return pixel_term, mask_term, depth_term


def image_terms(
    verts: torch.Tensor,
    K: torch.Tensor,
    faces: torch.Tensor,
    neighbour: torch.Tensor,
    face_uvs: torch.Tensor,
    face_tiles: torch.Tensor,
    textures: torch.Tensor,
    car_of: torch.Tensor,
    observed_rgb: torch.Tensor,
    foreground: torch.Tensor,
    observed_depth: torch.Tensor,
    near: float = 0.05,
    sigma: float = 0.5,
    radius: float | None = None,
    depth_loss: str = "absolute",
) -> dict[str, torch.Tensor]:
    """L_p, L_m and L_d of R renders of N cars, without gradients (see the module docstring).

    verts: (R, V, 3) float, each render's vertices, camera frame, metres; K: (R, 3, 3) its crop
        intrinsics; faces (F, 3) int64, counter-clockwise seen from outside, and neighbour
        (F, 3) int64 their ``face_neighbours``.
    face_uvs (F, 3, 2) float32, face_tiles (F,) int64: the template's texture layout;
    textures (N, 6, T, T, 3) float32; car_of (R,) int64: the car each render shows.
    observed_rgb (N, H, W, 3), foreground (N, H, W), observed_depth (N, H, W) float32: each
        car's crop (depth 0: invalid).
    near, sigma: ``RasterSettings``' near plane and silhouette softness; radius: its blur
        radius (None: ``sigma * ln(99)``). depth_loss: ``absolute``, ``centred`` or ``both``
        (the mean of the two), as ``fit.objective.losses``' depth term.
    Returns {"pixel", "mask", "depth"}: (R,) float32 CPU tensors.
    """
    # The loops index without bounds checks: every size and index is checked here.
    sizes = check_tensor(verts, "verts", ("R", "V", 3), floating=True)
    check_tensor(K, "K", ("R", 3, 3), sizes, floating=True)
    check_tensor(faces, "faces", ("F", 3), sizes, floating=False)
    check_tensor(neighbour, "neighbour", ("F", 3), sizes, floating=False)
    check_tensor(face_uvs, "face_uvs", ("F", 3, 2), sizes, floating=True)
    check_tensor(face_tiles, "face_tiles", ("F",), sizes, floating=False)
    check_tensor(textures, "textures", ("N", "tiles", "T", "T", 3), sizes, floating=True)
    check_tensor(car_of, "car_of", ("R",), sizes, floating=False)
    check_tensor(observed_rgb, "observed_rgb", ("N", "H", "W", 3), sizes, floating=True)
    check_tensor(foreground, "foreground", ("N", "H", "W"), sizes, floating=True)
    check_tensor(observed_depth, "observed_depth", ("N", "H", "W"), sizes, floating=True)
    for value, name, low, high in (
        (faces, "faces", 0, sizes["V"]),
        (neighbour, "neighbour", -1, sizes["F"]),
        (face_tiles, "face_tiles", 0, sizes["tiles"]),
        (car_of, "car_of", 0, sizes["N"]),
    ):
        if value.numel() and (int(value.min()) < low or int(value.max()) >= high):
            raise ValueError(
                f"{name} must be in [{low}, {high - 1}], got values in [{int(value.min())}, {int(value.max())}]"
            )
    radius = sigma * math.log(99.0) if radius is None else radius
    if depth_loss not in CENTRED_SHARES:
        raise ValueError(f"depth_loss must be one of {', '.join(CENTRED_SHARES)}, got {depth_loss!r}")
    height, width = sizes["H"], sizes["W"]

    def array(t: torch.Tensor, dtype) -> np.ndarray:
        return t.detach().to(dtype).contiguous().numpy()

    match_torch_threads()
    scene = (
        array(faces, torch.int64),
        array(neighbour, torch.int64),
        array(face_uvs, torch.float32),
        array(face_tiles, torch.int64),
        array(textures, torch.float32),
        array(observed_rgb, torch.float32),
        array(foreground, torch.float32),
        array(observed_depth, torch.float32),
        height,
        width,
        np.float32(near),
        np.float32(radius),
        np.float32(sigma),
        CENTRED_SHARES[depth_loss],
    )
    pixel, mask, depth = _image_terms(
        array(pixels_and_depth(verts, K), torch.float32),  # the rasteriser's u, v, z
        array(torch.sign(K[:, 0, 0] * K[:, 1, 1]), torch.float32),  # mirroring intrinsics flip the winding
        array(car_of, torch.int64),
        scene,
    )
    return {"pixel": torch.from_numpy(pixel), "mask": torch.from_numpy(mask), "depth": torch.from_numpy(depth)}
