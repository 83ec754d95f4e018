import numpy as np

from data_tools.kitti import read_labels
from data_tools.lidar_depth_cli import main
from fit.evidence.inputs import read_depth


def test_depth_at_labelled_cars_matches_their_distance(shared_dir, tmp_path, capsys):
    root = shared_dir / "kitti_sample" / "training"
    assert main(["--kitti-root", str(root), "--out", str(tmp_path)]) == 0
    checked = 0
    for path in sorted((root / "label_2").glob("*.txt")):
        depth = read_depth(tmp_path, path.stem)
        labels = read_labels(path)
        cars = labels.select((labels.type == "Car") & (labels.occluded == 0) & (labels.location[:, 2] < 40))
        for box, location in zip(cars.bbox, cars.location):
            x1, y1, x2, y2 = box.astype(int)
            values = depth[y1:y2, x1:x2]
            values = values[values > 0]
            if values.size < 20:
                continue
            # The nearest surface lies up to about half a car in front of the box's centre.
            assert abs(np.median(values) - location[2]) < 2.5
            checked += 1
    assert checked >= 3
    assert main(["--kitti-root", str(root), "--out", str(tmp_path)]) == 0  # rerun resumes
    assert "0 depth maps written" in capsys.readouterr().out


def test_missing_scans_is_one_line(tmp_path, capsys):
    assert main(["--kitti-root", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert "no such folder" in capsys.readouterr().err


def test_a_bad_frame_is_skipped_and_recorded_and_the_rest_written(tmp_path, capsys):
    import json

    import cv2

    from data_tools.kitti import Calibration, format_calibration

    K = np.array([[300.0, 0, 100, 0], [0, 300.0, 50, 0], [0, 0, 1, 0]])
    # velodyne x forward, y left, z up -> camera x right, y down, z forward
    velo_to_cam = np.array([[0.0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0]])
    root = tmp_path / "kitti"
    for sub in ("velodyne", "calib", "image_2"):
        (root / sub).mkdir(parents=True)
    points = np.array([[10.0, 0.0, 0.0, 1.0], [20.0, 1.0, 0.5, 1.0]], np.float32)
    for frame in ("000000", "000001", "000002"):
        cv2.imwrite(str(root / "image_2" / f"{frame}.png"), np.zeros((100, 200, 3), np.uint8))
        (root / "calib" / f"{frame}.txt").write_text(
            format_calibration(Calibration(K, K, K, K, np.eye(3), velo_to_cam))
        )
        points.tofile(root / "velodyne" / f"{frame}.bin")
    (root / "velodyne" / "000001.bin").write_bytes(b"\0" * 10)  # not float32 x 4
    assert main(["--kitti-root", str(root), "--out", str(tmp_path / "d")]) == 1
    assert sorted(p.name for p in (tmp_path / "d").glob("*.png")) == ["000000.png", "000002.png"]
    errors = [json.loads(line) for line in (tmp_path / "d" / "errors.jsonl").read_text().splitlines()]
    assert [e["frame"] for e in errors] == ["000001"] and "not a KITTI scan" in errors[0]["error"]
    assert "1 frames skipped" in capsys.readouterr().err
    depth = read_depth(tmp_path / "d", "000000")
    assert depth[50, 100] == 10.0
