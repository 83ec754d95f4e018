"""Offscreen renders are double-sided: open and inside-out meshes render without holes."""

import numpy as np
import trimesh

from data_tools.offscreen import OffscreenRenderer

K = np.array([[60.0, 0, 31.5], [0, 60.0, 31.5], [0, 0, 1]])


def box(open_side: bool = False, inside_out: bool = False) -> trimesh.Trimesh:
    mesh = trimesh.creation.box((1.0, 1.0, 1.0))
    mesh.apply_translation([0, 0, 4.0])
    faces = mesh.faces
    if open_side:  # drop the two triangles facing the camera (normal -z)
        normals = mesh.face_normals
        faces = faces[normals[:, 2] > -0.5]
    if inside_out:
        faces = faces[:, ::-1]
    return trimesh.Trimesh(mesh.vertices, faces, process=False)


def coverage(mesh, depth_only=False):
    with OffscreenRenderer((64, 64)) as renderer:
        image = renderer.render_mesh(mesh.vertices, mesh.faces, K, depth_only=depth_only)
    return image.depth > 0


def test_open_and_inside_out_meshes_render_their_full_silhouette():
    closed = coverage(box())
    assert closed.sum() > 300
    for kwargs in ({"open_side": True}, {"inside_out": True}, {"open_side": True, "inside_out": True}):
        for depth_only in (False, True):
            assert np.array_equal(coverage(box(**kwargs), depth_only), closed), (kwargs, depth_only)


def test_a_single_quad_renders_from_both_sides():
    quad = trimesh.Trimesh(
        [[-0.5, -0.5, 4], [0.5, -0.5, 4], [0.5, 0.5, 4], [-0.5, 0.5, 4]], [[0, 1, 2], [0, 2, 3]], process=False
    )
    flipped = trimesh.Trimesh(quad.vertices, quad.faces[:, ::-1], process=False)
    assert coverage(quad).sum() > 200
    assert np.array_equal(coverage(quad), coverage(flipped))
