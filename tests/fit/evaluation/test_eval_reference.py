import pytest

from fit import evaluate
from fit.evaluation.random_labels import random_split
from fit.evaluation.reference import reference_ap


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_fast_evaluator_matches_the_literal_devkit_transcription(seed):
    gt, pred = random_split(25, seed=seed, cars=5)
    ids = sorted(gt)
    result = evaluate(gt, pred, ious=(0.7, 0.5))
    gts, dets = [gt[f] for f in ids], [pred[f] for f in ids]
    checked = 0
    for metric in ("bbox", "bev", "3d", "aos"):
        for iou in (0.7, 0.5):
            for level in range(3):
                r40, r11 = reference_ap(
                    gts, dets, "car", "bbox" if metric == "aos" else metric, level, iou, aos=metric == "aos"
                )
                key = f"{iou:.2f}"
                assert result.ap["Car"][metric]["R40"][key][level] == pytest.approx(r40, abs=1e-9)
                assert result.ap["Car"][metric]["R11"][key][level] == pytest.approx(r11, abs=1e-9)
                checked += r40 > 0
    assert checked > 10
