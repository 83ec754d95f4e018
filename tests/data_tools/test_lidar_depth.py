import numpy as np

from data_tools.kitti import read_labels
from data_tools.lidar_depth_cli import main
from fit.inputs import read_depth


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
