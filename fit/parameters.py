"""The optimised variables of each car <-> camera-frame boxes and meshes <-> KITTI label rows.

Parameterisation (ROI-10D style, docs/method.md "Parameterisation"), per car, all (B, ...) float:

- ``offset`` (B, 2): the 2D reference point is ``(cu + offset_u * su, cv + 0.5 * sv + offset_v * sv)``
  with (cu, cv) the detection box centre and (su, sv) its half width and half height; the
  ``0.5 * sv`` starts it below the centre because the reference point is the box's bottom centre.
- ``depth`` (B,): ``z = mu_z + depth * sigma_z`` metres (camera z of the bottom centre).
- ``dims`` (B, 3): ``(h, w, l) = mu_d + dims * sigma_d`` metres.
- ``yaw`` (B, 2): (h_sin, h_cos); the allocentric angle is ``atan2(h_sin, h_cos)``, which is
  KITTI's alpha (observation angle); ``ry = alpha + atan2(x, z)`` of the bottom centre.

The bottom centre is the back-projection of the reference pixel at depth z through P2, whose
translation column is honoured: ``P2 @ [X; 1] = w (u, v, 1)`` with ``w = z + P2[2, 3]``.

Object to camera (as ``synth-kitti`` places cars): the decoded mesh is normalised to its own
axis-aligned extent (each axis to [-0.5, 0.5]), scaled to (l, h, w) along its (x, y, z), lifted
so its bottom (+y) is at the origin, turned by ry about camera y, and moved to the bottom
centre. The written 3D box is then exactly the box of the rendered mesh.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from prior.render.checks import check_tensor


@dataclass(frozen=True)
class Priors:
    """Car statistics (``configs/fit_paper.yaml``): depth mean / std, dimension means / stds (h, w, l)."""

    mean_depth: float = 28.01
    std_depth: float = 16.32
    mean_dims: tuple[float, float, float] = (1.53, 1.63, 3.88)
    std_dims: tuple[float, float, float] = (0.14, 0.10, 0.43)


@dataclass(frozen=True)
class Boxes3D:
    """Camera-frame boxes of B cars. location: (B, 3) bottom centre, metres; dims: (B, 3) h, w, l
    metres; ry: (B,) radians; alpha: (B,) radians (allocentric / observation angle)."""

    location: torch.Tensor
    dims: torch.Tensor
    ry: torch.Tensor
    alpha: torch.Tensor


def reference_pixel(offset: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
    """(B, 2) offsets and (B, 4) x1 y1 x2 y2 detection boxes -> (B, 2) pixel (u, v) of the bottom centre."""
    sizes = check_tensor(offset, "offset", ("B", 2), floating=True)
    check_tensor(boxes, "boxes", ("B", 4), sizes, floating=True)
    centre = 0.5 * (boxes[:, :2] + boxes[:, 2:])
    half = 0.5 * (boxes[:, 2:] - boxes[:, :2])
    return torch.stack(
        [centre[:, 0] + offset[:, 0] * half[:, 0], centre[:, 1] + 0.5 * half[:, 1] + offset[:, 1] * half[:, 1]], dim=1
    )


def back_project(pixel: torch.Tensor, depth: torch.Tensor, P: torch.Tensor) -> torch.Tensor:
    """Camera-frame point (B, 3) at camera z ``depth (B,)`` that ``P (3, 4)`` projects to ``pixel (B, 2)``.

    >>> P = torch.tensor([[700.0, 0, 600, 35], [0, 700, 180, 0], [0, 0, 1, 0]])
    >>> back_project(torch.tensor([[650.0, 250.0]]), torch.tensor([14.0]), P)
    tensor([[ 0.9500,  1.4000, 14.0000]])
    """
    sizes = check_tensor(pixel, "pixel", ("B", 2), floating=True)
    check_tensor(depth, "depth", ("B",), sizes, floating=True)
    check_tensor(P, "P", (3, 4), floating=True)
    return back_project_unchecked(pixel, depth, P)


def back_project_unchecked(pixel: torch.Tensor, depth: torch.Tensor, P: torch.Tensor) -> torch.Tensor:
    """``back_project`` without its checks, for callers inside a fit whose camera and pixels were
    checked once where the frame came in (``fit.evidence``); same contract."""
    K, t = P[:, :3], P[:, 3]
    w = depth + t[2]
    rhs = torch.stack([pixel[:, 0] * w, pixel[:, 1] * w, w], dim=1) - t
    return torch.linalg.solve(K, rhs.T).T


def translation_shift(P: torch.Tensor) -> torch.Tensor:
    """(3,) camera-frame shift ``K^-1 P[:, 3]``: rendering ``verts + shift`` with ``K = P[:, :3]``
    projects exactly like ``P`` (its translation column is about 6 cm of baseline on KITTI)."""
    check_tensor(P, "P", (3, 4), floating=True)
    return translation_shift_unchecked(P)


def translation_shift_unchecked(P: torch.Tensor) -> torch.Tensor:
    """``translation_shift`` without its check, for callers whose ``P (3, 4)`` float was checked
    where the frame came in (``fit.evidence``); same contract."""
    return torch.linalg.solve(P[:, :3], P[:, 3])


def alpha_to_ry(alpha: torch.Tensor, location: torch.Tensor) -> torch.Tensor:
    """KITTI ry from the observation angle alpha (B,) and bottom centre (B, 3), wrapped to (-pi, pi]."""
    return wrap_angle(alpha + torch.atan2(location[:, 0], location[:, 2]))


def wrap_angle(angle: torch.Tensor) -> torch.Tensor:
    """Angles to (-pi, pi]."""
    return torch.remainder(angle + torch.pi, 2 * torch.pi) - torch.pi


def boxes_from_variables(
    offset: torch.Tensor,
    depth: torch.Tensor,
    dims: torch.Tensor,
    yaw: torch.Tensor,
    det_boxes: torch.Tensor,
    P: torch.Tensor,
    priors: Priors,
) -> Boxes3D:
    """The camera-frame boxes the variables describe (see the module docstring); differentiable."""
    sizes = check_tensor(offset, "offset", ("B", 2), floating=True)
    check_tensor(depth, "depth", ("B",), sizes, floating=True)
    check_tensor(dims, "dims", ("B", 3), sizes, floating=True)
    check_tensor(yaw, "yaw", ("B", 2), sizes, floating=True)
    z = priors.mean_depth + depth * priors.std_depth
    location = back_project(reference_pixel(offset, det_boxes), z, P)
    metric = dims.new_tensor(priors.mean_dims) + dims * dims.new_tensor(priors.std_dims)
    return _posed(location, metric, yaw)


def turned(boxes: Boxes3D, yaw: torch.Tensor) -> Boxes3D:
    """``boxes`` at the angle the variables ``yaw (B, 2)`` (h_sin, h_cos) give, location and dims
    unchanged (differentiable): after the hypotheses turn the cars, only the angles change."""
    return _posed(boxes.location, boxes.dims, yaw)


def _posed(location: torch.Tensor, dims: torch.Tensor, yaw: torch.Tensor) -> Boxes3D:
    alpha = torch.atan2(yaw[:, 0], yaw[:, 1])
    return Boxes3D(location=location, dims=dims, ry=alpha_to_ry(alpha, location), alpha=alpha)


def normalise_extent(verts: torch.Tensor) -> torch.Tensor:
    """(B, V, 3) canonical verts -> each axis affinely mapped to [-0.5, 0.5] by the mesh's own box."""
    check_tensor(verts, "verts", ("B", "V", 3), floating=True)
    low, high = verts.amin(dim=1, keepdim=True), verts.amax(dim=1, keepdim=True)
    return (verts - 0.5 * (low + high)) / (high - low).clamp(min=1e-6)


def rotation_y(ry: torch.Tensor) -> torch.Tensor:
    """(B,) -> (B, 3, 3) rotation about camera y taking the object's x (length) to (cos ry, 0, -sin ry)."""
    c, s = torch.cos(ry), torch.sin(ry)
    zero, one = torch.zeros_like(ry), torch.ones_like(ry)
    return torch.stack([c, zero, s, zero, one, zero, -s, zero, c], -1).reshape(-1, 3, 3)


def place_mesh(unit_verts: torch.Tensor, location: torch.Tensor, dims: torch.Tensor, ry: torch.Tensor) -> torch.Tensor:
    """Unit-extent canonical verts (B, V, 3) -> camera frame (B, V, 3), metres (module docstring).

    location: (B, 3) bottom centres; dims: (B, 3) h, w, l; ry: (B,) radians.
    """
    sizes = check_tensor(unit_verts, "unit_verts", ("B", "V", 3), floating=True)
    check_tensor(location, "location", ("B", 3), sizes, floating=True)
    check_tensor(dims, "dims", ("B", 3), sizes, floating=True)
    check_tensor(ry, "ry", ("B",), sizes, floating=True)
    scale = torch.stack([dims[:, 2], dims[:, 0], dims[:, 1]], dim=1)  # x: length, y: height, z: width
    local = unit_verts * scale[:, None, :]
    local = (
        local
        - torch.stack([torch.zeros_like(dims[:, 0]), 0.5 * dims[:, 0], torch.zeros_like(dims[:, 0])], dim=1)[:, None]
    )
    return local @ rotation_y(ry).transpose(1, 2) + location[:, None, :]
