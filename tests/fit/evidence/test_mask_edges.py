from dataclasses import replace

import numpy as np
import pytest

from fit.config import FitConfig
from fit.fitter import FrameFitter
from data_tools.masks import grown
from fit.evidence.mask_edges import contour_contrast, snap_masks

from tests.fit.synthetic_frame import make_frame, two_cars
from tests.fit.test_fitter import decoder  # noqa: F401  (the module's small decoder fixture)


def slow_contrast(image, mask):
    """Pair by pair over every 4-neighbour pair of pixels."""
    steps = []
    height, width = mask.shape
    for y in range(height):
        for x in range(width):
            for dy, dx in ((0, 1), (1, 0)):
                if y + dy < height and x + dx < width and mask[y, x] != mask[y + dy, x + dx]:
                    steps.append(np.abs(image[y, x] - image[y + dy, x + dx]).sum())
    return float(np.mean(steps)) if steps else 0.0


def test_contour_contrast_matches_the_pair_by_pair_reference():
    rng = np.random.default_rng(3)
    image = rng.random((20, 30, 3)).astype(np.float32)
    mask = np.zeros((20, 30), bool)
    mask[4:15, 6:21] = True
    mask[8:11, 2:7] = True  # a notch that makes the contour uneven
    assert contour_contrast(image, mask) == pytest.approx(slow_contrast(image, mask), rel=1e-5)
    assert contour_contrast(image, np.zeros((20, 30), bool)) == 0.0
    with pytest.raises(ValueError, match=r"image must be \(H, W, C\) with \(H, W\) = mask's \(20, 30\)"):
        contour_contrast(image[:10], mask)


def square_scene(offset: int):
    """A textured car-like square on a darker textured road, and its mask grown by ``offset``."""
    rng = np.random.default_rng(5)
    image = 0.25 + 0.05 * rng.random((60, 90, 3)).astype(np.float32)
    image[15:45, 20:70] = 0.6 + 0.05 * rng.random((30, 50, 3))
    truth = np.zeros((60, 90), bool)
    truth[15:45, 20:70] = True
    return image, truth, grown(truth, offset)


@pytest.mark.parametrize("offset", [-3, -2, -1, 0, 1, 2, 3])
def test_a_grown_or_shrunk_mask_snaps_back_onto_the_edge(offset):
    image, truth, mask = square_scene(offset)
    snapped = snap_masks(image, mask[None])
    assert snapped.offsets.tolist() == [-offset]
    assert (snapped.masks[0] == truth).all()


def test_outside_reach_and_flat_images_keep_the_mask():
    image, truth, mask = square_scene(2)
    assert snap_masks(image, mask[None], reach=0).offsets.tolist() == [0]
    assert snap_masks(image, mask[None], reach=1).offsets.tolist() == [-1]  # as far as it may go
    flat = np.full_like(image, 0.4)
    kept = snap_masks(flat, mask[None])
    assert kept.offsets.tolist() == [0] and (kept.masks[0] == mask).all()
    tiny = np.zeros((60, 90), bool)
    tiny[30:33, 40:43] = True  # under MIN_PIXELS: no contour to read
    assert snap_masks(image, tiny[None]).offsets.tolist() == [0]


def test_bad_inputs():
    image, _, mask = square_scene(0)
    with pytest.raises(ValueError, match=r"masks must be \(N, H, W\) bool, got \(60, 90\)"):
        snap_masks(image, mask)
    with pytest.raises(ValueError, match=r"masks must be \(N, H, W\) bool, got \(1, 60, 90\) uint8"):
        snap_masks(image, mask[None].astype(np.uint8))
    with pytest.raises(ValueError, match=r"image must be \(H, W, 3\) with \(H, W\) = the masks' \(60, 90\)"):
        snap_masks(image[:, :50], mask[None])
    with pytest.raises(ValueError, match="reach must be an integer >= 0, got -1"):
        snap_masks(image, mask[None], reach=-1)
    with pytest.raises(ValueError, match="mask_snap_px must be"):
        FitConfig(mask_snap_px=-1)


def test_the_fitter_reads_snapped_masks_and_records_each_offset(decoder):  # noqa: F811
    inputs, _ = make_frame(decoder, two_cars(decoder))
    exact = inputs.detections.masks
    drawn = np.stack([grown(exact[0], 2), grown(exact[1], -1)])
    noisy = replace(inputs, detections=replace(inputs.detections, masks=drawn))
    fitter = FrameFitter(noisy, decoder, FitConfig(steps=1, mask_snap_px=3, size_cue="none", heading_cue="none"))
    assert fitter.mask_offsets.tolist() == [-2, 1] and "mask_snap" in fitter.timings.seconds
    assert (fitter.inputs.detections.masks == exact).mean() > 0.9999
    fit = fitter.run()
    assert [car.mask_offset_px for car in fit.cars] == [-2, 1]
    off = FrameFitter(noisy, decoder, FitConfig(steps=1, mask_snap_px=0, size_cue="none", heading_cue="none"))
    assert off.mask_offsets.tolist() == [0, 0] and (off.inputs.detections.masks == drawn).all()
    assert "mask_snap" not in off.timings.seconds
