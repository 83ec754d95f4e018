import math

import numpy as np
import pytest

from data_tools.kitti import (
    KittiFormatError,
    Labels,
    format_labels,
    parse_calibration,
    parse_labels,
    projected_boxes,
    read_calibration,
    read_frame_ids,
    read_labels,
    write_labels,
)
from fit import image_overlap


def _frames(shared_dir):
    root = shared_dir / "kitti_sample" / "training"
    return root, sorted(p.stem for p in (root / "label_2").glob("*.txt"))


def test_labels_round_trip_to_the_byte(shared_dir):
    root, ids = _frames(shared_dir)
    assert len(ids) == 6
    for frame in ids:
        text = (root / "label_2" / f"{frame}.txt").read_text()
        assert format_labels(parse_labels(text)) == text


def test_calibration_keeps_p2_translation(shared_dir):
    root, ids = _frames(shared_dir)
    calib = read_calibration(root / "calib" / f"{ids[0]}.txt")
    assert calib.P2.shape == (3, 4) and calib.R0_rect.shape == (3, 3) and calib.Tr_velo_to_cam.shape == (3, 4)
    assert 40 < calib.P2[0, 3] < 50  # fx times the ~6 cm offset of camera 2
    point = np.array([[2.0, 1.0, 20.0]])
    with_translation = calib.project_rect(point)
    without = (point @ calib.K.T)[:, :2] / point[:, 2:]
    assert abs(with_translation[0, 0] - without[0, 0]) > 1.5  # about 45 / 20 px


def test_alpha_and_projected_boxes_match_labels(shared_dir):
    root, ids = _frames(shared_dir)
    ious = []
    for frame in ids:
        labels = read_labels(root / "label_2" / f"{frame}.txt")
        calib = read_calibration(root / "calib" / f"{frame}.txt")
        objects = labels.select(labels.type != "DontCare")
        expected_alpha = objects.rotation_y - np.arctan2(objects.location[:, 0], objects.location[:, 2])
        wrapped = (objects.alpha - expected_alpha + math.pi) % (2 * math.pi) - math.pi
        # Labels carry two decimals: alpha, ry and the location each round by up to 0.005.
        assert np.abs(wrapped).max() < 0.015
        assert np.median(np.abs(wrapped)) < 0.01
        cars = objects.select((objects.type == "Car") & (objects.truncated == 0))
        ious += list(image_overlap(projected_boxes(cars, calib), cars.bbox))
    assert len(ious) >= 5
    assert min(ious) >= 0.9 and np.mean(ious) >= 0.95


def test_velodyne_points_fall_inside_labelled_cars(shared_dir):
    root, ids = _frames(shared_dir)
    checked = 0
    for frame in ids:
        labels = read_labels(root / "label_2" / f"{frame}.txt")
        calib = read_calibration(root / "calib" / f"{frame}.txt")
        points = np.fromfile(root / "velodyne" / f"{frame}.bin", dtype=np.float32).reshape(-1, 4)
        rect = calib.velo_to_rect(points[:, :3])
        cars = labels.select(labels.type == "Car")
        for i in range(len(cars)):
            if cars.location[i, 2] > 40:
                continue
            local = rect - cars.location[i]
            c, s = math.cos(cars.rotation_y[i]), math.sin(cars.rotation_y[i])
            along = c * local[:, 0] - s * local[:, 2]
            across = s * local[:, 0] + c * local[:, 2]
            h, w, length = cars.dimensions[i]
            inside = (np.abs(along) < length / 2) & (np.abs(across) < w / 2) & (local[:, 1] < 0) & (local[:, 1] > -h)
            # Lidar returns come from the car's surface: many inside the box, and a margin adds few.
            assert inside.sum() >= 20
            grown = (
                (np.abs(along) < length / 2 + 0.5)
                & (np.abs(across) < w / 2 + 0.5)
                & (local[:, 1] < 0.1)
                & (local[:, 1] > -h)
            )
            assert grown.sum() < 1.5 * inside.sum() + 30
            checked += 1
    assert checked >= 3


@pytest.mark.parametrize(
    "line, match",
    [
        ("Car 0 0 0 1 2 3 4 1 1 1 0 1", r"f.txt:1: expected 15 columns"),
        ("Car 0 0 zero 1 2 3 4 1 1 1 0 1 2 0", r"f.txt:1: alpha must be a number"),
        ("Car 0 0 0 1 2 3 4 -1 1 1 0 1 2 0", r"f.txt:1: dimensions must be non-negative"),
        ("Car 0 0.5 0 1 2 3 4 1 1 1 0 1 2 0", r"f.txt:1: occluded must be an integer"),
    ],
)
def test_malformed_label_lines_name_file_and_line(line, match):
    with pytest.raises(KittiFormatError, match=match):
        parse_labels(line + "\n", "f.txt")
    with pytest.warns(UserWarning, match="skipping"):
        assert len(parse_labels("Car 0 0 0 1 2 3 4 1 1 1 0 1 2 0\n" + line, "f.txt", lenient=True)) == 1


def test_malformed_calibration_names_file_and_line():
    with pytest.raises(KittiFormatError, match=r"c.txt:2: P1 needs 12 numbers, got 3"):
        parse_calibration("P0: " + " ".join(["1"] * 12) + "\nP1: 1 2 3\n", "c.txt")
    with pytest.raises(KittiFormatError, match="missing calibration entries"):
        parse_calibration("P0: " + " ".join(["1"] * 12) + "\n", "c.txt")


def test_write_labels_and_split_file(tmp_path):
    labels = parse_labels("Car 0.00 0 1.00 1.00 2.00 3.00 4.00 1.50 1.60 3.90 0.50 1.60 20.00 1.20 0.8765\n")
    write_labels(tmp_path / "000001.txt", labels)
    again = read_labels(tmp_path / "000001.txt")
    assert again.score[0] == pytest.approx(0.8765) and isinstance(again, Labels)
    (tmp_path / "val.txt").write_text("000001\n7\n0000000012\ndrive_3.a\n\n")  # ids as given, any length
    assert read_frame_ids(tmp_path / "val.txt") == ["000001", "7", "0000000012", "drive_3.a"]
    (tmp_path / "bad.txt").write_text("0001\na b\n")
    with pytest.raises(KittiFormatError, match="bad.txt:2: a frame id is letters"):
        read_frame_ids(tmp_path / "bad.txt")
    (tmp_path / "twice.txt").write_text("000012\n12\n")  # one frame number, two spellings
    with pytest.raises(KittiFormatError, match=r"twice.txt:2: frame id 12 is listed twice \(first at line 1, as 0"):
        read_frame_ids(tmp_path / "twice.txt")
