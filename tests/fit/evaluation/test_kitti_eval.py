import json
import math

import numpy as np
import pytest

from data_tools.kitti import Labels, format_labels
from fit import evaluate
from fit.commands.eval_kitti import main as eval_main


def car(
    x=0.0,
    z=20.0,
    box=(100.0, 100.0, 200.0, 160.0),
    score=math.nan,
    kind="Car",
    occ=0,
    trunc=0.0,
    alpha=0.0,
    dims=(1.5, 1.6, 3.9),
    ry=0.0,
):
    return Labels(
        type=np.array([kind], dtype=object),
        truncated=np.array([trunc]),
        occluded=np.array([occ], dtype=np.int64),
        alpha=np.array([alpha]),
        bbox=np.array([box], dtype=np.float64),
        dimensions=np.array([dims], dtype=np.float64),
        location=np.array([[x, 1.6, z]]),
        rotation_y=np.array([ry]),
        score=np.array([score]),
    )


def frames(n, make_gt, make_pred):
    gt = {f"{i:06d}": make_gt(i) for i in range(n)}
    pred = {f"{i:06d}": make_pred(i) for i in range(n)}
    return gt, pred


def ap(result, metric="3d", recall="R40", iou="0.70", cls="Car"):
    return result.ap[cls][metric][recall][iou]


def test_perfect_detections_give_100():
    gt, pred = frames(60, lambda i: car(x=i % 7), lambda i: car(x=i % 7, score=0.5 + i / 200))
    result = evaluate(gt, pred, ious=(0.7,))
    for metric in ("bbox", "bev", "3d", "aos"):
        for recall in ("R40", "R11"):
            assert ap(result, metric, recall) == pytest.approx([100.0] * 3)


def test_single_detection_follows_the_devkit_recall_sampling():
    # With one ground truth the devkit samples only recall 1 at index 0: R40 skips it, R11 keeps it.
    result = evaluate({"000000": car()}, {"000000": car(score=0.9)}, ious=(0.7,))
    assert ap(result, "3d", "R40") == [0.0, 0.0, 0.0]
    assert ap(result, "3d", "R11") == pytest.approx([100 / 11] * 3)


def test_overlap_just_above_and_below_the_threshold():
    # BEV IoU of two equal boxes shifted along the length axis by d: (l - d) / (l + d).
    length = 3.9
    for target, expected in ((0.7 + 1e-6, 100.0), (0.7 - 1e-6, 0.0)):
        shift = length * (1 - target) / (1 + target)
        gt, pred = frames(50, lambda i: car(), lambda i: car(x=shift, score=0.5))
        result = evaluate(gt, pred, ious=(0.7,))
        assert ap(result, "bev")[0] == pytest.approx(expected, abs=1e-6)


def test_false_positive_above_every_true_positive():
    def pred(i):
        detections = [car(score=0.5)]
        if i == 0:
            detections.append(car(x=30.0, box=(400.0, 100, 500, 160), score=0.99))
        return Labels.concatenate(detections)

    result = evaluate(*frames(50, lambda i: car(), pred), ious=(0.7,))
    # The curve is precision 50/51 at every recall point after the max-filter.
    assert ap(result, "3d")[0] == pytest.approx(100 * 50 / 51, abs=1e-6)
    assert ap(result, "bbox")[0] == pytest.approx(100 * 50 / 51, abs=1e-6)


def test_dontcare_and_van_detections_are_not_false_positives():
    dontcare = car(kind="DontCare", box=(400.0, 100, 500, 160), dims=(-1, -1, -1), x=-1000, z=-1000)

    def pred(i):
        return Labels.concatenate(
            [
                car(score=0.5),
                car(x=30.0, box=(405.0, 105, 495, 155), score=0.99),
                car(x=-8.0, box=(600.0, 100, 700, 160), score=0.99),
            ]
        )

    gt = lambda i: Labels.concatenate([car(), dontcare, car(kind="Van", x=-8.0, box=(600.0, 100, 700, 160))])
    result = evaluate(*frames(50, gt, pred), ious=(0.7,))
    # In 2D the DontCare region swallows its detection; the Van's match is ignored.
    assert ap(result, "bbox")[0] == pytest.approx(100.0)
    # In BEV / 3D, DontCare regions have no extent (as in the devkit): that detection is an FP.
    assert ap(result, "3d")[0] == pytest.approx(100 * 50 / 100, abs=1e-6)


@pytest.mark.parametrize(
    "height, expected",
    [(40.0, [0.0, 100.0, 100.0]), (40.01, [100.0, 100.0, 100.0]), (25.0, [0.0, 0.0, 0.0]), (25.5, [0.0, 100.0, 100.0])],
)
def test_ground_truth_height_boundaries(height, expected):
    # Ground truth of height exactly 40.00 (25.00) is ignored for easy (moderate): height <= min.
    box = (100.0, 100.0, 200.0, 100.0 + height)
    result = evaluate(*frames(50, lambda i: car(box=box), lambda i: car(box=box, score=0.5)), ious=(0.7,))
    assert ap(result, "bbox") == pytest.approx(expected)


def test_detection_height_is_truncated_like_the_devkit():
    # A detection 24.99 px tall is int-truncated to 24 < 25 and ignored for moderate and hard;
    # it then matches nothing, so the ground truth (30 px tall) is missed.
    gt_box, det_box = (100.0, 100.0, 200.0, 130.0), (100.0, 102.0, 200.0, 126.99)
    result = evaluate(*frames(50, lambda i: car(box=gt_box), lambda i: car(box=det_box, score=0.5)), ious=(0.5,))
    assert result.ap["Car"]["bbox"]["R40"]["0.50"][1] == 0.0
    det_box = (100.0, 102.0, 200.0, 127.0)
    result = evaluate(*frames(50, lambda i: car(box=gt_box), lambda i: car(box=det_box, score=0.5)), ious=(0.5,))
    assert result.ap["Car"]["bbox"]["R40"]["0.50"][1] == pytest.approx(100.0)


def test_occlusion_and_truncation_levels():
    result = evaluate(*frames(50, lambda i: car(occ=1, trunc=0.2), lambda i: car(score=0.5)), ious=(0.7,))
    assert ap(result, "3d") == pytest.approx([0.0, 100.0, 100.0])
    result = evaluate(*frames(50, lambda i: car(occ=2, trunc=0.4), lambda i: car(score=0.5)), ious=(0.7,))
    assert ap(result, "3d") == pytest.approx([0.0, 0.0, 100.0])


def test_score_ties_and_empty_frames():
    # Half the detections are right, half wrong, all with the same score: one threshold, precision 1/2.
    def pred(i):
        return car(score=0.5) if i % 2 == 0 else car(x=20.0, score=0.5)

    gt = {**{f"{i:06d}": car() for i in range(60)}, **{f"{i:06d}": Labels() for i in range(60, 70)}}
    result = evaluate(gt, {f"{i:06d}": pred(i) for i in range(60)}, ious=(0.7,))
    # 30 TPs out of 60 GT: recall reaches 1/2 at precision 1/2.
    assert ap(result, "3d")[0] == pytest.approx(100 * 0.5 * 20 / 40, abs=1e-6)
    # Frames with no ground truth but detections add false positives.
    pred_fp = {**{f"{i:06d}": car(score=0.5) for i in range(60)}, "000065": car(score=0.9)}
    result = evaluate(gt, pred_fp, ious=(0.7,))
    assert ap(result, "3d")[0] == pytest.approx(100 * 60 / 61, abs=1e-6)


def test_aos_uses_alpha():
    result = evaluate(*frames(50, lambda i: car(alpha=0.0), lambda i: car(alpha=math.pi / 2, score=0.5)), ious=(0.7,))
    assert ap(result, "aos")[0] == pytest.approx(50.0)
    assert ap(result, "bbox")[0] == pytest.approx(100.0)


def test_shuffling_frames_and_detections_does_not_change_ap():
    rng = np.random.default_rng(1)

    def noisy(i):
        parts = []
        for k in range(3):
            parts.append(
                car(
                    x=k * 5 + rng.normal(0, 0.3),
                    z=20 + rng.normal(0, 0.5),
                    box=(100.0 + 150 * k, 100, 200 + 150 * k, 160),
                    score=float(rng.uniform()),
                )
            )
        return Labels.concatenate(parts)

    gt = {
        f"{i:06d}": Labels.concatenate(
            [car(x=k * 5.0, box=(100.0 + 150 * k, 100, 200 + 150 * k, 160)) for k in range(3)]
        )
        for i in range(40)
    }
    pred = {f: noisy(i) for i, f in enumerate(gt)}
    base = evaluate(gt, pred)
    ids = list(gt)
    rng.shuffle(ids)
    shuffled = {f: pred[f].select(rng.permutation(len(pred[f]))) for f in ids}
    again = evaluate({f: gt[f] for f in ids}, shuffled, frame_ids=ids)
    assert again.ap == base.ap
    assert 0 < base.ap["Car"]["3d"]["R40"]["0.50"][0] < 100


def test_bad_arguments():
    with pytest.raises(ValueError, match="classes"):
        evaluate({"000000": car()}, {}, classes=("Truck",))
    with pytest.raises(ValueError, match="ious"):
        evaluate({"000000": car()}, {}, ious=(1.5,))
    with pytest.raises(ValueError, match="score column"):
        evaluate({"000000": car()}, {"000000": car()})


def _write(folder, name, labels):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{name}.txt").write_text(format_labels(labels))


def test_cli_end_to_end(tmp_path, capsys):
    for i in range(45):
        _write(tmp_path / "gt", f"{i:06d}", car(x=i % 5))
        if i != 3:
            _write(tmp_path / "pred", f"{i:06d}", car(x=i % 5, score=0.8))
    _write(tmp_path / "pred", "999999", car(score=0.8))
    (tmp_path / "split.txt").write_text("\n".join(f"{i:06d}" for i in range(45)) + "\n")
    rc = eval_main(
        [
            "--gt",
            str(tmp_path / "gt"),
            "--pred",
            str(tmp_path / "pred"),
            "--split",
            str(tmp_path / "split.txt"),
            "--iou",
            "0.7",
            "0.5",
            "--json",
            str(tmp_path / "out.json"),
            "--plot",
            str(tmp_path / "plots"),
        ]
    )
    assert rc == 0
    printed = capsys.readouterr()
    assert "note: ignoring 1 prediction files not among the frames evaluated (e.g. 999999.txt)" in printed.err
    data = json.loads((tmp_path / "out.json").read_text())
    assert set(data) == {"bbox", "bev", "3d", "aos", "P41"}
    assert set(data["3d"]) == {"R11", "R40"} and set(data["3d"]["R40"]) == {"0.70", "0.50"}
    assert len(data["P41"]["3d"]["0.70"][0]) == 41
    # 44 of 45 cars found at precision 1: the sampled curve stops at recall 39/40 (44/45 = 0.978).
    assert data["3d"]["R40"]["0.70"][0] == pytest.approx(97.5)
    assert (tmp_path / "plots" / "pr_car_0.70.png").stat().st_size > 1000
    assert "AP|R40" in printed.out


def test_cli_reports_malformed_lines_with_file_and_line(tmp_path, capsys):
    _write(tmp_path / "gt", "000000", car())
    (tmp_path / "pred").mkdir()
    (tmp_path / "pred" / "000000.txt").write_text(
        "Car 0 0 0 1 2 3 4 1.5 1.6 3.9 0 1 20 0 0.9\nCar 0 0 zero 1 2 3 4 1 1 1 0 1 2 0 0.9\n"
    )
    assert eval_main(["--gt", str(tmp_path / "gt"), "--pred", str(tmp_path / "pred")]) == 2
    assert "000000.txt:2: alpha must be a number" in capsys.readouterr().err
    with pytest.warns(UserWarning, match="skipping malformed line"):
        assert eval_main(["--gt", str(tmp_path / "gt"), "--pred", str(tmp_path / "pred"), "--lenient"]) == 0


def test_pedestrian_ignores_person_sitting_and_car_detections():
    def gt(i):
        return Labels.concatenate(
            [
                car(kind="Pedestrian", dims=(1.7, 0.6, 0.8)),
                car(kind="Person_sitting", x=5.0, box=(300.0, 100, 340, 160), dims=(1.2, 0.6, 0.8)),
            ]
        )

    def pred(i):
        return Labels.concatenate(
            [
                car(kind="Pedestrian", dims=(1.7, 0.6, 0.8), score=0.6),
                car(kind="Pedestrian", x=5.0, box=(300.0, 100, 340, 160), dims=(1.2, 0.6, 0.8), score=0.9),
                car(kind="Car", x=-6.0, box=(500.0, 100, 600, 160), score=0.99),
            ]
        )

    result = evaluate(*frames(50, gt, pred), classes=("Pedestrian",), ious=(0.5,))
    # The sitting person's match is ignored, the Car detection is another class: precision 1.
    assert result.ap["Pedestrian"]["3d"]["R40"]["0.50"][0] == pytest.approx(100.0)
    both = evaluate(*frames(50, gt, pred), classes=("Car", "Pedestrian"), ious=(0.5,))
    assert set(both.to_json()) == {"Car", "Pedestrian"}


def test_cli_says_how_near_the_boxes_are_and_what_the_detections_allow(tmp_path, capsys):
    detections = []
    for i in range(50):
        _write(tmp_path / "gt", f"{i:06d}", car(x=0.0, z=20.0))
        _write(tmp_path / "pred", f"{i:06d}", car(x=0.0, z=20.0 + (0.5 if i < 40 else 3.0), score=0.8))
        if i < 25:  # the detector found half of the cars: no fit can score above that
            box = {"bbox": [100.0, 100.0, 100.0, 60.0], "score": 0.9 - 0.01 * i, "segmentation": {}}
            detections.append({"image_id": i, **box})
    (tmp_path / "dets.json").write_text(json.dumps(detections))
    args = ["--gt", str(tmp_path / "gt"), "--pred", str(tmp_path / "pred"), "--iou", "0.7", "0.5"]
    assert eval_main([*args, "--detections", str(tmp_path / "dets.json")]) == 0
    out = capsys.readouterr().out
    assert "50 true cars paired with a prediction by 2D box (IoU >= 0.5): centres within 1 m of the truth 80 %" in out
    line = next(row for row in out.splitlines() if row.startswith("the detections' own 2D boxes"))
    assert "@0.70 50.0" in line, line  # precision 1 up to recall 0.5: 20 of the 40 recall points
    assert eval_main([*args, "--detections", str(tmp_path / "nothing.json")]) == 2
    assert "--detections " in capsys.readouterr().err
