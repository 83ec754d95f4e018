import numpy as np

from data_tools.kitti import parse_labels
from fit.evaluation.car_groups import GROUPS, car_groups

TRUTH = parse_labels(
    "Car 0.00 0 0 100 100 200 180 1.5 1.6 3.2 -2.0 1.6 15.0 0\n"  # whole, visible, short
    "Car 0.40 1 0 0 100 60 180 1.5 1.6 4.0 -6.0 1.6 10.0 0\n"  # cut 0.3-0.5, partly hidden
    "Car 0.00 2 0 400 100 500 170 1.5 1.7 4.8 4.0 1.6 25.0 0\n"  # whole, largely hidden, long
    "Car 0.00 0 0 600 100 700 170 1.5 1.7 4.0 4.0 1.6 55.0 0\n"  # beyond 40 m: not counted
)


def test_each_car_counts_once_in_each_grouping():
    table = car_groups({"f": TRUTH}, {"f": TRUTH}, ["f"])
    for grouping in GROUPS:
        assert sum(row["cars"] for row in table[grouping].values()) == 3


def test_found_cars_and_their_errors_fall_in_their_groups():
    fitted = parse_labels(
        "Car 0 0 0 100 100 200 180 1.5 1.6 3.2 -2.0 1.6 16.0 0 0.9\n"  # 1 m too far
        "Car 0 0 0 0 100 60 180 1.5 1.6 4.0 -6.0 1.6 10.0 0 0.9\n"  # exact
    )
    table = car_groups({"f": TRUTH}, {"f": fitted}, ["f"])
    assert table["truncation"]["cut 0.3-0.5"] == {
        "cars": 1,
        "found": 1.0,
        "centre_error": 0.0,
        "bev_05": 1.0,
        "length_error": 0.0,
    }
    assert table["length"]["< 3.7 m"]["centre_error"] == 1.0
    assert table["occlusion"]["largely (2)"]["found"] == 0.0
    assert np.isnan(table["occlusion"]["largely (2)"]["centre_error"])
    assert table["truncation"]["cut > 0.5"]["cars"] == 0 and np.isnan(table["truncation"]["cut > 0.5"]["found"])
