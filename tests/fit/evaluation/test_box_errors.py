"""fit.evaluation.box_errors: pairs by image box, and each part of a box put right in turn."""

import numpy as np

from data_tools.kitti import Labels, format_labels

from fit.evaluation.box_errors import PARTS, pairs, part_overlaps, run_table


def cars(rows):
    """rows: (x, z, ry, l, bbox) cars 1.5 m high, 1.6 m wide."""
    n = len(rows)
    return Labels(
        type=np.array(["Car"] * n, dtype=object),
        truncated=np.zeros(n),
        occluded=np.zeros(n, dtype=np.int64),
        alpha=np.zeros(n),
        bbox=np.array([r[4] for r in rows], dtype=np.float64),
        dimensions=np.array([[1.5, 1.6, r[3]] for r in rows]),
        location=np.array([[r[0], 1.65, r[1]] for r in rows]),
        rotation_y=np.array([r[2] for r in rows]),
        score=np.full(n, 0.9),
    )


def test_each_part_put_right_lifts_the_box_it_spoils(tmp_path):
    truth = cars([(0, 20, 0.0, 4.0, [100, 100, 200, 160]), (4, 20, 0.0, 4.0, [300, 100, 400, 160])])
    # the first fitted 2.5 m too far (along its ray), the second turned by 60 degrees; listed in the other order
    fitted = cars([(4, 20, np.pi / 3, 4.0, [305, 100, 405, 160]), (0, 22.5, 0.0, 4.0, [102, 100, 202, 160])])
    assert sorted(pairs(truth, fitted, 40.0)) == [(0, 1), (1, 0)]
    far, _ = part_overlaps(truth, fitted, 0, 1)
    turned, _ = part_overlaps(truth, fitted, 1, 0)
    as_fitted, depth, heading = (PARTS.index(p) for p in ("as fitted", "depth", "heading"))
    assert far[as_fitted] < 0.5 and far[depth] > 0.99 and far[heading] < 0.5
    assert turned[as_fitted] < 0.5 and turned[heading] > 0.99 and turned[depth] < 0.5
    assert pairs(truth, fitted, 10.0) == []  # both are 20 m away
    (tmp_path / "synth" / "training" / "label_2").mkdir(parents=True)
    (tmp_path / "fits" / "data").mkdir(parents=True)
    (tmp_path / "synth" / "training" / "label_2" / "000000.txt").write_text(format_labels(truth))
    (tmp_path / "fits" / "data" / "000000.txt").write_text(format_labels(fitted))
    table = run_table(tmp_path / "synth", tmp_path / "fits", 40.0)
    assert table["pairs"] == 2 and table["share"].tolist() == [0.0, 0.5, 0.5, 0.0, 1.0]
    assert np.isclose(table["depth_error"], 0.0625) and table["depth_within_5"] == 0.5  # 0 and 0.125
