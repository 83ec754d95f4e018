"""Rasterisation: which faces matter at each pixel, then differentiable fragment quantities.

Two stages, in the spirit of nvdiffrast and PyTorch3D:

1. *Selection* (no gradients, vectorised "kernel"): every front-facing triangle is tested on
   the pixel centres of a small power-of-two tile holding its box (one matrix product per tile
   shape evaluates its planes) and a z-buffer (``scatter_reduce`` over packed int64 keys:
   inverse-depth bits, then face id) keeps the front-most covering face of each pixel.
   Silhouette edges (an edge between a front-facing and a back-facing or culled face, whose far
   side is empty) enumerate the pixels within ``blur_radius`` of them and the nearest one is
   kept. The work is proportional to the covered area plus the silhouette length times the
   blur radius; there is no pixels x faces tensor.
2. *Recompute* (differentiable, plain PyTorch): each candidate face's perspective-correct
   barycentric weights are planes in screen space, computed once per face from the projected
   vertices (the selection tests the same planes, detached); covered pixels evaluate their
   face's planes, and for the (pixel, edge) pairs the signed distance to the silhouette is
   recomputed. Autograd gives exact gradients of barycentrics, depth and distance with
   respect to ``verts`` and ``K``. Where the selection runs compiled (``selection_kernels``,
   CPU), so does the recompute after the planes (``recompute_kernels``: the same formulas in
   two loops, with the backward written out); the PyTorch code here is its reference.

Conventions and choices:

- Pixel centres are at integer (u, v) (see ``camera``); image buffers are channels-last.
- By default meshes are treated as closed and wound counter-clockwise seen from outside (like
  the cube template): back-facing triangles are culled. ``RasterSettings(double_sided=True)``
  draws both sides of every triangle, for open or inconsistently wound meshes (see there for
  what counts as a silhouette edge then).
- Near plane: a triangle with any vertex at z < ``near`` (including behind the camera) is
  culled whole, not clipped. Its edges then bound the silhouette of its front-facing
  neighbours.
- ``depth`` is the camera z of the front-most surface at covered pixel centres and
  ``background_depth`` (0, as in KITTI depth maps) elsewhere. It is hard (no blur at the
  border); its gradient flows through the barycentrics to all three vertices of the face.
- ``signed_distance`` is the pixel distance from the pixel centre to the nearest silhouette
  edge, positive where the centre is covered, +inf (covered) or -inf (not covered) beyond
  ``blur_radius``. ``silhouette`` turns it into a soft alpha with ``sigmoid(d / sigma)``,
  which gives non-zero, correctly signed gradients on both sides of the boundary.
- A pixel's *surface point* is the front-most covered point at its centre or, for an
  uncovered pixel within the blur radius, the nearest point of the nearest silhouette edge.
  ``face_index`` and ``bary`` describe that point, so colours can be blended at the border.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import torch

from . import recompute_kernels, selection_kernels, selection_torch
from .camera import check_intrinsics, pixels_and_depth
from .checks import check_image_size, check_tensor

_SELECTIONS = ("auto", "torch", "numba")


@dataclass(frozen=True)
class RasterSettings:
    """How to rasterise.

    sigma: softness of the silhouette in pixels (``alpha = sigmoid(d / sigma)``).
    blur_radius: pixels beyond which an edge no longer softens a pixel; None picks
        ``sigma * ln(99)`` (where the sigmoid has fallen to 1 %).
    near: metres; faces with a vertex closer than this are culled.
    background_depth: depth value written where no face covers the pixel centre.
    double_sided: draw back-facing faces too (open or inconsistently wound meshes, such as
        real car models). Off for the closed, outward-wound template, where back faces are
        always hidden and culling them is free speed. Silhouette edges of a double-sided mesh
        are its boundary edges (an edge with no face across it), edges next to a culled face,
        and fold edges (between a face seen from the front and one seen from the back); as
        for closed meshes, an edge softens a covered pixel only where its far side is empty.
    selection: how the no-gradient selection step runs: "torch" (vectorised tensor code, any
        device), "numba" (compiled loops, CPU tensors only; ``selection_kernels``) or "auto"
        (numba on the CPU, torch elsewhere). Both select the same faces and edges; with
        "numba" the differentiable recompute also runs compiled (``recompute_kernels``), whose
        values and gradients agree with the PyTorch path's to rounding.
    """

    sigma: float = 0.5
    blur_radius: float | None = None
    near: float = 0.05
    background_depth: float = 0.0
    double_sided: bool = False
    selection: str = "auto"

    def __post_init__(self) -> None:
        if self.selection not in _SELECTIONS:
            raise ValueError(f"selection must be one of {', '.join(_SELECTIONS)}, got {self.selection!r}")
        if not self.sigma > 0:
            raise ValueError(f"sigma must be positive, got {self.sigma}")
        if self.blur_radius is not None and not self.blur_radius >= 0:
            raise ValueError(f"blur_radius must be >= 0, got {self.blur_radius}")
        if not self.near > 0:
            raise ValueError(f"near must be positive, got {self.near}")

    @property
    def radius(self) -> float:
        return self.sigma * math.log(99.0) if self.blur_radius is None else float(self.blur_radius)


@dataclass(frozen=True)
class Fragments:
    """Per-pixel rasterisation result, channels-last.

    face_index: (B, H, W) int64 face of the pixel's surface point, -1 for none.
    bary: (B, H, W, 3) perspective-correct barycentrics of the surface point in that face
        (zeros where face_index is -1); differentiable.
    depth: (B, H, W) camera z in metres at covered pixel centres, background elsewhere;
        differentiable.
    covered: (B, H, W) bool, the pixel centre is inside a face (the hard silhouette).
    signed_distance: (B, H, W) pixels to the nearest silhouette edge, positive inside,
        +-inf beyond the blur radius; differentiable.
    """

    face_index: torch.Tensor
    bary: torch.Tensor
    depth: torch.Tensor
    covered: torch.Tensor
    signed_distance: torch.Tensor


@dataclass(frozen=True)
class _Candidates:
    """Faces of the batch, seen from the camera (no gradients, float32)."""

    u: torch.Tensor  # (3 corners, B*F) pixel column of each corner
    v: torch.Tensor  # (3 corners, B*F) pixel row
    z: torch.Tensor  # (3 corners, B*F) camera depth
    front: torch.Tensor  # (B*F,) bool: drawn (in front of the near plane, and facing the camera unless double-sided)
    facing: torch.Tensor  # (B*F,) bool: its front (counter-clockwise side) faces the camera
    face_ids: torch.Tensor  # (Nf,) flat B*F index of the front faces whose box holds pixel centres
    box: torch.Tensor  # (4, Nf) first column, last column, first row, last row of pixel centres


@dataclass(frozen=True)
class _Selection:
    covered_pixel: torch.Tensor  # (Nc,) flat index into B*H*W
    covered_row: torch.Tensor  # (Nc,) index into the candidates' face_ids
    edge_pixel: torch.Tensor  # (Ne,) flat index into B*H*W
    edge_face: torch.Tensor  # (Ne,) flat index into B*F
    edge_slot: torch.Tensor  # (Ne,) 0..2: edge from corner slot to corner slot + 1
    edge_covered: torch.Tensor  # (Ne,) bool
    covered_image: torch.Tensor  # (B*H*W,) bool


def check_mesh(verts: torch.Tensor, faces: torch.Tensor) -> dict:
    """Check ``verts (B, V, 3)`` (finite float) and ``faces (F, 3)`` (int, in range)."""
    sizes = check_tensor(verts, "verts", ("B", "V", 3), floating=True, finite=True)
    check_tensor(faces, "faces", ("F", 3), sizes, floating=False)
    if sizes["B"] == 0:
        raise ValueError("verts must hold at least one mesh, got an empty batch (0, V, 3)")
    if faces.numel():
        low, high = int(faces.min()), int(faces.max())
        if low < 0 or high >= sizes["V"]:
            raise ValueError(f"faces must index vertices in [0, {sizes['V'] - 1}], got values in [{low}, {high}]")
    return sizes


@dataclass
class _Topology:
    """What every render of one face list needs again: adjacency and batch-offset faces."""

    faces: torch.Tensor
    neighbours: torch.Tensor
    global_faces: dict[tuple[int, int], torch.Tensor]


_TOPOLOGY_CACHE: list[_Topology] = []


def _topology(faces: torch.Tensor) -> _Topology:
    # The last few topologies are kept (checked by exact equality of ``faces``): the fitter
    # and the trainer render one face list thousands of times.
    for known in _TOPOLOGY_CACHE:
        if known.faces.shape == faces.shape and known.faces.device == faces.device and torch.equal(known.faces, faces):
            return known
    entry = _Topology(faces.clone(), _face_neighbours(faces), {})
    _TOPOLOGY_CACHE.insert(0, entry)
    del _TOPOLOGY_CACHE[4:]
    return entry


def face_neighbours(faces: torch.Tensor) -> torch.Tensor:
    """For each face edge slot (corner k to k + 1), the face across that edge.

    faces: (F, 3) int64. Returns (F, 3) int64, -1 where the edge is on an open border.
    Answers are cached per face list (see ``_topology``).
    """
    check_tensor(faces, "faces", ("F", 3), floating=False)
    return _topology(faces).neighbours


def _face_neighbours(faces: torch.Tensor) -> torch.Tensor:
    num_faces = faces.shape[0]
    start = faces
    end = faces[:, [1, 2, 0]]
    key = torch.minimum(start, end) * (int(faces.max()) + 1 if num_faces else 1) + torch.maximum(start, end)
    key = key.reshape(-1)
    order = torch.argsort(key)
    sorted_key = key[order]
    same = sorted_key[1:] == sorted_key[:-1]
    # Only pair i with i + 1 when i is not itself the second of a pair (non-manifold edges
    # pair up arbitrarily, which is good enough for silhouettes).
    first = same.clone()
    if first.numel() > 1:
        first[1:] &= ~same[:-1]
    left = order[:-1][first]
    right = order[1:][first]
    neighbour = torch.full((num_faces * 3,), -1, dtype=torch.long, device=faces.device)
    neighbour[left] = right // 3
    neighbour[right] = left // 3
    return neighbour.reshape(num_faces, 3)


def _gather_corners(proj_t: torch.Tensor, global_faces: torch.Tensor, face_ids: torch.Tensor) -> torch.Tensor:
    """(3, B*V) projected vertices, (3, B*F) global faces, (N,) ids -> (3 coords, 3 corners, N).

    ``gather`` on a channels-first copy: its backward (a scatter-add) is several times faster
    on the CPU than that of a row ``index_select``.
    """
    vertex_ids = global_faces.gather(1, face_ids[None].expand(3, -1)).reshape(1, -1)
    return proj_t.gather(1, vertex_ids.expand(3, -1)).reshape(3, 3, -1)


def _global_faces(faces: torch.Tensor, batch: int, num_verts: int) -> torch.Tensor:
    """(F, 3) faces -> (3 corners, B*F) indices into the batch's flat (B*V) vertices (cached)."""
    known = _topology(faces).global_faces
    if (batch, num_verts) not in known:
        if len(known) >= 4:
            known.clear()
        offsets = torch.arange(batch, device=faces.device, dtype=faces.dtype) * num_verts
        known[(batch, num_verts)] = (faces.t()[:, None, :] + offsets[None, :, None]).reshape(3, -1)
    return known[(batch, num_verts)]


@torch.no_grad()
def _candidates(
    proj_t: torch.Tensor,
    global_faces: torch.Tensor,
    orientation: torch.Tensor,
    num_faces: int,
    height: int,
    width: int,
    settings: RasterSettings,
) -> _Candidates:
    """proj_t: (3, B*V) projected vertices (u, v, z), any float dtype; this runs in float32."""
    # Structure of arrays: each of u, v, z is (3 corners, B*F), every row contiguous.
    u, v, z = proj_t.to(torch.float32).gather(1, global_faces.reshape(1, -1).expand(3, -1)).reshape(3, 3, -1)
    area = (u[1] - u[0]) * (v[2] - v[0]) - (v[1] - v[0]) * (u[2] - u[0])
    alive = z.amin(0) >= settings.near
    # y points down, so with positive focal lengths a face seen from outside has negative area;
    # mirroring intrinsics (fx * fy < 0) flip the sign.
    facing = area * orientation.repeat_interleave(num_faces) < 0
    front = alive if settings.double_sided else alive & facing
    # Pixel-centre box of each face, clipped to the image.
    col0 = torch.ceil(u.amin(0)).clamp(min=0)
    col1 = torch.floor(u.amax(0)).clamp(max=width - 1)
    row0 = torch.ceil(v.amin(0)).clamp(min=0)
    row1 = torch.floor(v.amax(0)).clamp(max=height - 1)
    # A face whose clipped box holds no pixel centre (about a quarter of the front faces of a
    # small crop) takes no part in the coverage tests.
    face_ids = torch.nonzero(front & (col1 >= col0) & (row1 >= row0) & (area.abs() > 1e-12)).squeeze(1)
    box = torch.stack([col0, col1, row0, row1]).gather(1, face_ids[None].expand(4, -1))
    return _Candidates(u, v, z, front, facing, face_ids, box)


def _weight_planes(proj_t: torch.Tensor, global_faces: torch.Tensor, candidates: _Candidates) -> torch.Tensor:
    """Perspective-correct barycentric weights of the candidate faces as planes (differentiable).

    Twice the signed area of the sub-triangle opposite corner k, seen from a pixel centre at
    (x, y) from the face's box corner (first column, first row), is affine: c_k + a_k x + b_k y.
    Divided by twice the face's area and the corner's depth z_k it is lambda_k / z_k, so the
    three weights sum to 1 / depth and normalised they are the barycentrics. Returns
    (3: c / a / b, 3 corners, Nf) in the dtype of ``proj_t``.
    """
    cu, cv, cz = _gather_corners(proj_t, global_faces, candidates.face_ids)  # each (3 corners, Nf)
    # Relative to the box corner: small numbers, so the coefficients lose nothing to cancellation.
    du, dv = cu - candidates.box[0].to(cu.dtype), cv - candidates.box[2].to(cu.dtype)
    du_next, dv_next, du_prev, dv_prev = du.roll(-1, 0), dv.roll(-1, 0), du.roll(1, 0), dv.roll(1, 0)
    coef_c = du_next * dv_prev - dv_next * du_prev
    twice_area = coef_c.sum(0)  # the sub-areas add up to twice the face's area
    # A face that is degenerate on screen (seen exactly edge-on) can pass the candidates' area
    # test by rounding and come out with zero area here: its weights would be inf and its
    # backward NaN, for every vertex of the batch. It gets constant planes that put every pixel
    # centre outside (c = -1, a = b = 0), from a finite denominator, so it covers nothing and
    # passes no gradient.
    degenerate = twice_area.abs() <= 1e-12
    scale = torch.where(degenerate, 0.0, 1.0 / (cz * torch.where(degenerate, 1.0, twice_area)))
    constant = torch.where(degenerate, -1.0, coef_c * scale)
    return torch.stack([constant, (dv_next - dv_prev) * scale, (du_prev - du_next) * scale])


def _use_kernels(settings: RasterSettings, device: torch.device) -> bool:
    """Whether the selection runs in ``selection_kernels`` (see ``RasterSettings.selection``)."""
    return settings.selection == "numba" or (settings.selection == "auto" and device.type == "cpu")


@torch.no_grad()
def _select(
    candidates: _Candidates,
    weights: torch.Tensor,
    faces: torch.Tensor,
    batch: int,
    height: int,
    width: int,
    settings: RasterSettings,
) -> _Selection:
    """weights: (3, 3, Nf) planes from ``_weight_planes``, detached."""
    device = weights.device
    kernels = _use_kernels(settings, device)
    if kernels:
        covered_image, covered_pixel, covered_row = selection_kernels.coverage(
            weights.to(torch.float32),
            _tolerance(candidates),
            candidates.box,
            candidates.face_ids // faces.shape[0],
            batch,
            height,
            width,
        )
    else:
        covered_image, covered_pixel, covered_row = selection_torch.coverage(
            candidates, weights.to(torch.float32), _tolerance(candidates), batch, height, width, faces.shape[0]
        )
    edges = (selection_kernels if kernels else selection_torch).nearest_edges(
        candidates.u,
        candidates.v,
        candidates.front,
        candidates.facing,
        face_neighbours(faces),
        covered_image,
        batch,
        height,
        width,
        settings.radius,
    )
    if edges is None:
        empty = torch.zeros(0, dtype=torch.long, device=device)
        return _Selection(
            covered_pixel,
            covered_row,
            empty,
            empty,
            empty,
            torch.zeros(0, dtype=torch.bool, device=device),
            covered_image,
        )
    edge_pixel, edge_face, edge_slot = edges
    return _Selection(
        covered_pixel,
        covered_row,
        edge_pixel,
        edge_face,
        edge_slot,
        covered_image.index_select(0, edge_pixel),
        covered_image,
    )


def _tolerance(candidates: _Candidates) -> torch.Tensor:
    """(3 corners, Nf): the weights' tolerance, 1e-6 in barycentric units (1e-6 / z_k in weight
    units), so that centres exactly on a shared edge are never lost to rounding."""
    return 1e-6 / candidates.z.gather(1, candidates.face_ids[None].expand(3, -1))


def _check_inputs(verts, faces, K, image_size, settings: RasterSettings) -> tuple[dict, int, int]:
    """``rasterize``'s argument checks; returns (the bound sizes, H, W)."""
    sizes = check_mesh(verts, faces)
    check_intrinsics(K, sizes=sizes)
    height, width = check_image_size(image_size)
    if K.dtype != verts.dtype:
        raise ValueError(f"K must have the dtype of verts ({verts.dtype}), got {K.dtype}")
    if settings.selection == "numba" and verts.device.type != "cpu":
        raise ValueError(f"RasterSettings(selection='numba') runs on CPU tensors only, got verts on {verts.device}")
    return sizes, height, width


def _compiled_fragments(
    proj_t, global_faces, candidates, weights, selection, num_faces, batch, height, width, settings
):
    """``Fragments`` of a selection from ``recompute_kernels`` (the CPU path)."""
    face_local, bary, depth, signed_distance = recompute_kernels.recompute(
        proj_t,
        global_faces,
        candidates.face_ids,
        candidates.box,
        weights,
        selection,
        num_faces,
        height,
        width,
        settings.background_depth,
    )
    shape = (batch, height, width)
    return Fragments(
        face_index=face_local.reshape(shape),
        bary=bary.t().reshape(*shape, 3),
        depth=depth.reshape(shape),
        covered=selection.covered_image.reshape(shape),
        signed_distance=signed_distance.reshape(shape),
    )


def rasterize(
    verts: torch.Tensor,
    faces: torch.Tensor,
    K: torch.Tensor,
    image_size: Sequence[int],
    settings: RasterSettings = RasterSettings(),
) -> Fragments:
    """Rasterise a batch of meshes that share their faces.

    verts: (B, V, 3) float32 or float64, camera frame (x right, y down, z forward), metres.
    faces: (F, 3) int64 vertex indices, counter-clockwise seen from outside.
    K: (B, 3, 3) intrinsics with any fx, fy, skew, cx, cy; same dtype as verts.
    image_size: (H, W), any aspect ratio.
    Returns ``Fragments`` of (B, H, W) buffers.

    Example (a unit cube 4 m ahead fills the middle of a 16 x 16 image):
        >>> from prior.render import cube_template
        >>> cube = cube_template(grid_size=2)
        >>> verts = cube.verts[None] + torch.tensor([0.0, 0.0, 4.0])
        >>> K = torch.tensor([[[20.0, 0, 7.5], [0, 20.0, 7.5], [0, 0, 1]]])
        >>> fragments = rasterize(verts, cube.faces, K, (16, 16))
        >>> int(fragments.covered.sum()), round(float(fragments.depth[0, 8, 8]), 3)
        (36, 3.5)
    """
    sizes, height, width = _check_inputs(verts, faces, K, image_size, settings)
    faces = faces.to(device=verts.device, dtype=torch.long)
    batch, num_verts = sizes["B"], sizes["V"]
    num_faces = faces.shape[0]
    proj = pixels_and_depth(verts, K)
    orientation = torch.sign(K[:, 0, 0] * K[:, 1, 1]).detach().to(torch.float32)
    global_faces = _global_faces(faces, batch, num_verts)
    proj_t = proj.reshape(-1, 3).t().contiguous()  # (3, B*V): u, v, z rows
    candidates = _candidates(proj_t.detach(), global_faces, orientation, num_faces, height, width, settings)
    # One table a face, computed once however many pixels the face covers: the coverage test
    # uses it detached, the covered pixels' barycentrics and depth are two multiply-adds on it.
    kernels = _use_kernels(settings, verts.device)
    # The compiled recompute takes these planes as values and differentiates them itself: there
    # they need no graph.
    with torch.set_grad_enabled(torch.is_grad_enabled() and not kernels):
        weights = _weight_planes(proj_t, global_faces, candidates)  # (3, 3 corners, Nf)
    selection = _select(candidates, weights.detach(), faces, batch, height, width, settings)
    if kernels:
        return _compiled_fragments(
            proj_t, global_faces, candidates, weights, selection, num_faces, batch, height, width, settings
        )

    device, dtype = verts.device, verts.dtype
    num_pixels = batch * height * width

    # Lookup tables instead of integer division: a gather is several times cheaper.
    column_of = torch.arange(width, device=device, dtype=dtype).repeat(batch * height)
    row_of = torch.arange(height, device=device, dtype=dtype).repeat_interleave(width).repeat(batch)

    def pixel_centres(pixel: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return column_of.index_select(0, pixel), row_of.index_select(0, pixel)

    # Covered pixels: perspective-correct barycentrics and depth of the front face.
    origin_u, origin_v = candidates.box[0].to(dtype), candidates.box[2].to(dtype)
    row = selection.covered_row
    weight_c, weight_a, weight_b = weights.reshape(9, -1).gather(1, row[None].expand(9, -1)).reshape(3, 3, -1).unbind(0)
    pu, pv = pixel_centres(selection.covered_pixel)
    x = pu - origin_u.index_select(0, row)
    y = pv - origin_v.index_select(0, row)
    weighted = torch.addcmul(torch.addcmul(weight_c, weight_a, x), weight_b, y)  # (3, Nc)
    covered_depth = 1.0 / weighted.sum(0)
    covered_bary = weighted * covered_depth
    covered_face = candidates.face_ids.index_select(0, row)

    # Pixels near the silhouette: signed distance to the edge; surface point for uncovered ones.
    faces_total = batch * num_faces
    slot_next = (selection.edge_slot + 1) % 3
    ends = torch.cat(
        [selection.edge_slot * faces_total + selection.edge_face, slot_next * faces_total + selection.edge_face]
    )
    end_ids = global_faces.reshape(-1).index_select(0, ends)
    # u, v, z of the edge's first and second corner, each (Ne,); unbind: one stack in backward.
    su, eu, sv, ev, sz, ez = proj_t.gather(1, end_ids[None].expand(3, -1)).reshape(6, -1).unbind(0)
    pu, pv = pixel_centres(selection.edge_pixel)
    du, dv = eu - su, ev - sv
    from_u, from_v = pu - su, pv - sv
    t = ((from_u * du + from_v * dv) / (du * du + dv * dv).clamp(min=1e-20)).clamp(0, 1)
    offset_u = from_u - t * du
    offset_v = from_v - t * dv
    # The tiny epsilon keeps the gradient finite for a centre exactly on the edge.
    distance = torch.sqrt(offset_u * offset_u + offset_v * offset_v + 1e-12)
    signed = torch.where(selection.edge_covered, distance, -distance)
    # Uncovered pixels take the edge point as their surface point: screen-space t to the
    # parameter of the 3D edge point that projects there.
    outside = torch.nonzero(~selection.edge_covered).squeeze(1)
    outside_pixel = selection.edge_pixel.index_select(0, outside)
    t, sz, ez = (value.index_select(0, outside) for value in (t, sz, ez))
    w_end = t / ez
    s = w_end / ((1 - t) / sz + w_end)

    face_local = torch.full((num_pixels,), -1, dtype=torch.long, device=device)
    face_local.index_copy_(0, selection.covered_pixel, covered_face % num_faces)
    face_local.index_copy_(0, outside_pixel, selection.edge_face.index_select(0, outside) % num_faces)
    # Channels-first; scatter_ rather than index_copy_, because the backward of a scatter is a
    # gather, which runs in parallel on the CPU. An edge point has weight 1 - s on the edge's
    # first corner and s on its second. The buffers are fresh, so the scatters go in place.
    corner = torch.arange(3, device=device)[:, None]
    first = (corner == selection.edge_slot.index_select(0, outside)).to(dtype)  # (3, No)
    second = (corner == slot_next.index_select(0, outside)).to(dtype)
    bary = torch.zeros(3, num_pixels, dtype=dtype, device=device)
    bary.scatter_(1, selection.covered_pixel[None].expand(3, -1), covered_bary)
    bary.scatter_(1, outside_pixel[None].expand(3, -1), first * (1 - s) + second * s)
    depth = torch.full((num_pixels,), settings.background_depth, dtype=dtype, device=device)
    depth.scatter_(0, selection.covered_pixel, covered_depth)
    covered = selection.covered_image
    signed_distance = torch.where(covered, math.inf, -math.inf).to(dtype)
    signed_distance.scatter_(0, selection.edge_pixel, signed)
    shape = (batch, height, width)
    return Fragments(
        face_index=face_local.reshape(shape),
        bary=bary.t().reshape(*shape, 3),
        depth=depth.reshape(shape),
        covered=covered.reshape(shape),
        signed_distance=signed_distance.reshape(shape),
    )
