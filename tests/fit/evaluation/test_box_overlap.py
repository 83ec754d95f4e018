import math

import numpy as np
import pytest
from shapely.geometry import Polygon

from data_tools.kitti import box_corners
from fit import box3d_overlap, ground_overlap, image_overlap


def _polygon(loc, dims, ry):
    corners = box_corners(dims[None], loc[None], np.array([ry]))[0, :4]
    return Polygon(corners[:, [0, 2]])


def _random_boxes(rng, n):
    loc = np.stack([rng.uniform(-3, 3, n), rng.uniform(0, 2, n), rng.uniform(-3, 3, n)], 1)
    dims = np.stack([rng.uniform(1, 2, n), rng.uniform(0.5, 2.5, n), rng.uniform(1, 5, n)], 1)
    return loc, dims, rng.uniform(-math.pi, math.pi, n)


def test_bev_and_3d_overlap_match_polygon_clipping():
    rng = np.random.default_rng(0)
    la, da, ra = _random_boxes(rng, 40)
    lb, db, rb = _random_boxes(rng, 30)
    bev = ground_overlap(la, da, ra, lb, db, rb)
    iou3d = box3d_overlap(la, da, ra, lb, db, rb)
    inside = ground_overlap(la, da, ra, lb, db, rb, criterion=0)
    assert (bev > 0).sum() > 100
    for i in range(40):
        pa = _polygon(la[i], da[i], ra[i])
        for j in range(30):
            pb = _polygon(lb[j], db[j], rb[j])
            inter = pa.intersection(pb).area
            assert bev[i, j] == pytest.approx(inter / (pa.area + pb.area - inter), abs=1e-9)
            assert inside[i, j] == pytest.approx(inter / pa.area, abs=1e-9)
            height = max(0.0, min(la[i, 1], lb[j, 1]) - max(la[i, 1] - da[i, 0], lb[j, 1] - db[j, 0]))
            va, vb = pa.area * da[i, 0], pb.area * db[j, 0]
            expected = inter * height / (va + vb - inter * height)
            assert iou3d[i, j] == pytest.approx(expected, abs=1e-9)


def test_identical_nested_and_touching_boxes():
    loc = np.array([[1.0, 1.5, 10.0]])
    dims = np.array([[1.5, 1.6, 3.9]])
    ry = np.array([0.3])
    assert ground_overlap(loc, dims, ry, loc, dims, ry)[0, 0] == pytest.approx(1.0)
    assert box3d_overlap(loc, dims, ry, loc, dims, ry)[0, 0] == pytest.approx(1.0)
    small = dims * np.array([[1.0, 0.5, 0.5]])
    assert ground_overlap(loc, small, ry, loc, dims, ry)[0, 0] == pytest.approx(0.25)
    # Touching along the length axis (ry = 0 puts the length along x): zero overlap.
    shifted = loc + np.array([[3.9, 0.0, 0.0]])
    zero = np.zeros(1)
    assert ground_overlap(loc, dims, zero, shifted, dims, zero)[0, 0] == pytest.approx(0.0, abs=1e-12)
    # ry = pi/2 is the same rectangle as the length along z.
    swapped = np.array([[1.5, 3.9, 1.6]])
    assert ground_overlap(loc, dims, np.array([math.pi / 2]), loc, swapped, zero)[0, 0] == pytest.approx(1.0)
    # Stacked vertically: same footprint, disjoint heights.
    above = loc - np.array([[0.0, 1.5, 0.0]])
    assert box3d_overlap(loc, dims, ry, above, dims, ry)[0, 0] == 0.0


def test_image_overlap_known_answers():
    a = np.array([0.0, 0.0, 10.0, 10.0])
    b = np.array([5.0, 0.0, 15.0, 10.0])
    assert image_overlap(a, b) == pytest.approx(50 / 150)
    assert image_overlap(a, b, criterion=0) == pytest.approx(0.5)
    assert image_overlap(a, np.array([10.0, 0, 20, 10])) == 0.0
