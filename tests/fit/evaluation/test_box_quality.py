import math

import numpy as np
import pytest

from data_tools.kitti import Labels
from fit.evaluation.box_quality import collect_matches, match_cars, pinned_fraction, quality_table, view_of


def labels(rows, kind="Car"):
    """rows: (x, z, ry, l) cars 1.5 m high and 1.6 m wide."""
    n = len(rows)
    return Labels(
        type=np.array([kind] * n, dtype=object),
        truncated=np.zeros(n),
        occluded=np.zeros(n, dtype=np.int64),
        alpha=np.zeros(n),
        bbox=np.zeros((n, 4)),
        dimensions=np.array([[1.5, 1.6, r[3]] for r in rows]),
        location=np.array([[r[0], 1.65, r[1]] for r in rows]),
        rotation_y=np.array([r[2] for r in rows]),
        score=np.full(n, 0.9),
    )


def test_a_flipped_car_is_matched_and_counted_as_flipped():
    truth = labels([(0, 10, 0.3, 4.0), (5, 20, -1.0, 4.4), (-6, 30, 2.0, 3.6)])
    fitted = labels([(5.1, 20.2, -1.0 + math.pi, 4.3), (0.1, 10.1, 0.35, 4.0)])  # the third car missed
    assert sorted((i, j) for i, j, _ in match_cars(truth, fitted)) == [(0, 1), (1, 0)]
    matches = collect_matches({"1": truth}, {"1": fitted}, ["1"])
    table = quality_table(matches)
    assert table["matched"] == 2 and table["flip_rate"] == 0.5
    assert table["length"]["median_rel_error"] == pytest.approx((0 + 0.1 / 4.4) / 2)


def test_only_cars_and_near_cars_count():
    truth = Labels.concatenate(
        [labels([(0, 10, 0.0, 4.0), (3, 50, 0.0, 4.0)]), labels([(-3, 10, 0.0, 5.0)], kind="Van")]
    )
    fitted = labels([(0, 10, 0.0, 4.0), (3, 50, 0.0, 4.0), (-3, 10, 0.0, 5.0)])
    assert [(i, j) for i, j, _ in match_cars(truth, fitted, max_depth=40)] == [(0, 0)]
    with pytest.raises(ValueError, match="by must be bev or image"):
        match_cars(truth, fitted, by="3d")


def test_pinned_lengths_are_seen_and_correlation_is_measured():
    true = np.linspace(3.5, 4.5, 10)
    truth = labels([(3 * k, 10 + 3 * k, 0.0, v) for k, v in enumerate(true)])
    pinned = labels([(3 * k, 10 + 3 * k, 0.0, 3.88 + 0.001 * (k % 2)) for k in range(10)])
    table = quality_table(collect_matches({"a": truth}, {"a": pinned}, ["a"]))
    assert table["length"]["pinned"] == 1.0
    following = labels([(3 * k, 10 + 3 * k, 0.0, v * 1.02) for k, v in enumerate(true)])
    table = quality_table(collect_matches({"a": truth}, {"a": following}, ["a"]))
    assert table["length"]["pearson"] == pytest.approx(1.0) and table["length"]["pinned"] == 0.1
    assert pinned_fraction(np.array([])) == 0.0


def test_no_match_gives_an_empty_table():
    assert quality_table(collect_matches({"a": labels([(0, 10, 0, 4)])}, {"a": labels([(20, 40, 0, 4)])}, ["a"])) == {
        "matched": 0
    }


def test_flips_are_counted_by_view():
    # ry = alpha + atan2(x, z): a car straight ahead (x = 0) has alpha = ry.
    truth = labels([(0, 10, math.pi / 2, 4.0), (0, 20, 0.1, 4.0), (0, 30, math.pi / 4, 4.0)])
    fitted = labels([(0, 10, -math.pi / 2, 4.0), (0, 20, 0.1, 4.0), (0, 30, math.pi / 4, 4.0)])
    views = quality_table(collect_matches({"a": truth}, {"a": fitted}, ["a"]))["flip_by_view"]
    assert views == {
        "end-on": {"matched": 1, "flip_rate": 1.0},
        "oblique": {"matched": 1, "flip_rate": 0.0},
        "side-on": {"matched": 1, "flip_rate": 0.0},
    }
    # A car off to the side is seen along another line of sight: 45 degrees to the left, a
    # car heading along the camera's x axis (ry = 0) is seen obliquely, not side-on.
    assert view_of(np.array([0.0 - math.atan2(-10, 10)])).tolist() == [1]
    first = np.array([0])
    only_end_on = quality_table(collect_matches({"a": truth.select(first)}, {"a": fitted.select(first)}, ["a"]))
    assert only_end_on["flip_by_view"]["side-on"] == {"matched": 0, "flip_rate": None}


def test_size_errors_are_given_by_view():
    # The end-on car's length is 10 % off, the oblique one's 5 %, the side-on one's exact.
    truth = labels([(0, 10, math.pi / 2, 4.0), (0, 20, math.pi / 4, 4.0), (0, 30, 0.1, 4.0)])
    fitted = labels([(0, 10, math.pi / 2, 4.4), (0, 20, math.pi / 4, 4.2), (0, 30, 0.1, 4.0)])
    views = quality_table(collect_matches({"a": truth}, {"a": fitted}, ["a"]))["size_by_view"]
    assert views["end-on"] == {"matched": 1, "height": 0.0, "width": 0.0, "length": pytest.approx(0.1)}
    assert views["oblique"]["length"] == pytest.approx(0.05) and views["side-on"]["length"] == 0.0
    first = np.array([0])
    only_end_on = quality_table(collect_matches({"a": truth.select(first)}, {"a": fitted.select(first)}, ["a"]))
    assert only_end_on["size_by_view"]["side-on"] == {"matched": 0, "height": None, "width": None, "length": None}


def test_flips_by_margin_groups_the_least_sure_first():
    from fit.evaluation.box_quality import flips_by_margin

    margin = np.array([0.3, np.nan, 0.01, np.inf, 0.02, 0.5])
    flipped = np.array([False, True, True, False, True, False])
    groups = flips_by_margin(margin, flipped, 2)
    assert [g["matched"] for g in groups] == [3, 2]  # the car without a margin is left out
    assert groups[0] == {"matched": 3, "flip_rate": 2 / 3, "margin_below": 0.3}
    assert groups[1]["flip_rate"] == 0.0 and groups[1]["margin_below"] == np.inf
    assert flips_by_margin(np.full(2, np.nan), flipped[:2]) == []
