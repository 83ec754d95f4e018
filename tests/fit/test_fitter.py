import math
from dataclasses import fields, replace

import numpy as np
import pytest
import torch

from data_tools.kitti import parse_labels, format_labels
from fit.config import FitConfig, load_fit_config
from configs import config_path
from fit.evidence.crops import sample_crops
from fit.fitter import TIMED, FrameFitter, fit_frame
from fit.objective.losses import TERMS
from fit.evidence.inputs import Detections, FrameInputs
from prior.decoder import Decoder, DecoderConfig

from tests.fit.synthetic_frame import decoder_car, make_frame, two_cars

ROOT = __import__("pathlib").Path(__file__).resolve().parents[2]
PAPER = load_fit_config(config_path("fit_paper.yaml"))


def paper(**changes) -> FitConfig:
    """The paper's settings with ``changes``: these tests' known answers are the paper's method."""
    return FitConfig.from_dict({**PAPER.to_dict(), **changes})


SMALL = DecoderConfig(texture_size=16, texture_widths=(8, 8, 4), shape_widths=(32, 64))


@pytest.fixture(scope="module")
def decoder():
    torch.manual_seed(0)
    return Decoder(SMALL).eval()


@pytest.fixture(scope="module")
def frame(decoder):
    return make_frame(decoder, two_cars(decoder))


def angle_difference(a, b, period=2 * math.pi):
    return np.abs((np.asarray(a) - np.asarray(b) + period / 2) % period - period / 2)


@pytest.mark.slow
def test_known_answer_from_the_paper_initialisation(decoder, frame):
    inputs, truth = frame
    fit = fit_frame(inputs, decoder, paper(depth_init="mean"))
    assert len(fit.labels) == 2
    assert np.abs(fit.labels.location - truth.location).max() < 0.5
    assert np.abs(fit.labels.dimensions / truth.dimensions - 1).max() < 0.10
    # A randomly initialised decoder's car is nearly front / back symmetric, so its yaw is
    # defined up to 180 degrees only; a trained prior's cars are not.
    assert angle_difference(fit.labels.rotation_y, truth.rotation_y, math.pi).max() < math.radians(10)


def test_labels_parse_and_agree_with_the_projected_mesh(decoder, frame):
    inputs, _ = frame
    fit = fit_frame(inputs, decoder, paper(steps=5))
    parsed = parse_labels(format_labels(fit.labels))
    assert len(parsed) == 2 and (parsed.score > 0).all() and (parsed.score <= 0.9).all()
    alpha = parsed.rotation_y - np.arctan2(parsed.location[:, 0], parsed.location[:, 2])
    assert angle_difference(alpha, parsed.alpha).max() < 0.011
    fitter = FrameFitter(inputs, decoder, paper(steps=1))
    result = fitter.run()
    # The 2D box is the box of the projected mesh (clipped to the image).
    from fit.parameters import normalise_extent, place_mesh
    from prior.render.camera import perspective

    boxes = fitter.boxes()
    with torch.no_grad():
        verts = place_mesh(
            normalise_extent(decoder(fitter.shape, fitter.texture).verts), boxes.location, boxes.dims, boxes.ry
        )
        uv = perspective(verts, fitter.P)
    assert np.allclose(result.labels.bbox, torch.cat([uv.amin(1), uv.amax(1)], 1).numpy(), atol=1e-3)
    assert set(result.cars[0].to_json()) >= {"location", "dimensions", "variables", "losses", "confidence"}


def test_seeded_per_frame_and_deterministic(decoder, frame):
    inputs, _ = frame
    a = fit_frame(inputs, decoder, paper(steps=4))
    b = fit_frame(inputs, decoder, paper(steps=4))
    assert np.array_equal(a.labels.location, b.labels.location)
    other = FrameInputs("000008", inputs.image, inputs.calib, inputs.detections, inputs.depth)
    c = fit_frame(other, decoder, paper(steps=4))
    assert not np.array_equal(a.labels.rotation_y, c.labels.rotation_y)


def test_ablation_switches_do_what_they_say(decoder, frame):
    inputs, _ = frame
    depth_only = FrameFitter(
        inputs, decoder, paper(steps=3, pixel_weight=0, box_weight=0, mask_weight=0, dimension_weight=0)
    )
    start = depth_only.texture.detach().clone()
    depth_only.run()
    assert torch.equal(depth_only.texture.detach(), start)  # depth alone never touches the texture
    frozen = FrameFitter(inputs, decoder, paper(steps=3, shapes="random"))
    shape = frozen.shape.detach().clone()
    frozen.run()
    assert torch.equal(frozen.shape.detach(), shape) and shape.norm(dim=1).min() > 0.5
    cuboid = FrameFitter(inputs, decoder, paper(steps=2, shapes="cuboid"))
    assert cuboid.run().labels.dimensions.shape == (2, 3)
    full = fit_frame(inputs, decoder, paper(steps=2))
    none = fit_frame(inputs, decoder, paper(steps=2, confidence="none"))
    assert np.allclose(none.labels.score, 0.9) and (full.labels.score < 0.9).all()
    median = FrameFitter(inputs, decoder, paper(steps=1, depth_init="median"))
    assert 8 < float(median.boxes().location[0, 2].detach()) < 16  # from the depth map, not mu_z = 28 m
    single = FrameFitter(inputs, decoder, paper(steps=2, hypotheses=["h"], scorer="ssim")).run()
    assert len(single.labels) == len(single.cars) == 2 and {car.hypothesis for car in single.cars} == {"h"}


def test_shape_init_norm_keeps_the_draw_direction(decoder, frame):
    inputs, _ = frame
    drawn = FrameFitter(inputs, decoder, paper(steps=1))
    unit = FrameFitter(inputs, decoder, paper(steps=1, shape_init_norm=1.0))
    assert drawn.shape.norm(dim=1).max() < 0.1  # N(0, 0.01) in 8 dimensions: |h| ~ 0.03
    assert torch.allclose(unit.shape.norm(dim=1), torch.ones(2))
    assert torch.allclose(unit.shape, drawn.shape / drawn.shape.norm(dim=1, keepdim=True))
    assert torch.equal(unit.texture, drawn.texture)  # the texture keeps the paper's draw
    with pytest.raises(ValueError, match="shape_init_norm must be >= 0"):
        FitConfig(shape_init_norm=-1.0)


def test_filtering_and_frames_without_cars(decoder, frame):
    inputs, _ = frame
    small = Detections(
        inputs.detections.masks,
        inputs.detections.boxes * np.array([1, 1, 1, 0]) + np.array([0, 0, 0, 90.0]),
        inputs.detections.scores,
    )
    empty = FrameInputs("000009", inputs.image, inputs.calib, small, inputs.depth)
    fit = fit_frame(empty, decoder, paper(steps=2))
    assert len(fit.labels) == 0 and fit.cars == []
    # A frame without usable cars is a valid, empty fit: every attribute and step work.
    fitter = FrameFitter(empty, decoder, paper(steps=2))
    assert fitter.num_cars == 0 and fitter.boxes().location.shape == (0, 3)
    losses = fitter.step()
    assert losses.total.shape == (0,) and set(losses.terms) == set(TERMS)
    fit = fitter.run()
    assert len(fit.labels) == 0 and fit.cars == []


def test_hypothesis_schedule(decoder, frame):
    inputs, _ = frame
    every = FrameFitter(inputs, decoder, paper(steps=1))
    assert all(every.scores_hypotheses(step) for step in range(10))
    warm = FrameFitter(inputs, decoder, paper(steps=1, hypothesis_warmup=3, hypothesis_every=4))
    assert [step for step in range(12) if warm.scores_hypotheses(step)] == [0, 1, 2, 4, 8]
    never = FrameFitter(inputs, decoder, paper(steps=1, hypothesis_warmup=2, hypothesis_every=0))
    assert [step for step in range(12) if never.scores_hypotheses(step)] == [0, 1]


def test_sample_crops_matches_integer_crops():
    image = torch.arange(20 * 30 * 1, dtype=torch.float32).reshape(20, 30, 1)
    boxes = torch.tensor([[4.5, 2.5, 12.5, 10.5]])  # pixel edges: 8 x 8 pixels from (5, 3)
    crop = sample_crops(image, boxes, (8, 8), "nearest")
    assert torch.equal(crop[0, ..., 0], image[3:11, 5:13, 0])


def test_fit_config_strict(tmp_path):
    assert (
        load_fit_config(ROOT / "configs" / "fit.yaml") == FitConfig() == load_fit_config()
    )  # the base documents the defaults ...
    import yaml

    documented = yaml.safe_load((ROOT / "configs" / "fit.yaml").read_text())
    assert set(documented) == {f.name for f in fields(FitConfig)}  # ... every key of them
    assert PAPER.ground_weight == 0 and PAPER.depth_init == "mean" and PAPER.steps == 150 and PAPER.lifter == "none"
    real = load_fit_config(config_path("fit_kitti.yaml"))
    assert real.road_plane == "fitted" and real.depth_calibration == "road"  # real roads are not one plane
    assert FitConfig().depth_calibration == "road+contact"
    assert load_fit_config(None, {"steps": 7}).steps == 7
    bad = tmp_path / "bad.yaml"
    for text, message in (
        ("stpes: 3\n", "unknown key 'stpes'"),
        ("scorer: lpips\n", "scorer must be one of loss, image, ssim"),
        ("hypotheses: [random]\n", "hypotheses must start with 'h'"),
        ("steps: many\n", "steps must be an integer"),
    ):
        bad.write_text(text)
        with pytest.raises(ValueError, match=message):
            load_fit_config(bad)


def test_ground_weight_holds_cars_on_the_road(decoder, frame):
    inputs, truth = frame
    # A road 1 m below the camera, where the cars stand about 1.6 m below it: the ground term
    # alone pulls them up towards it, and its loss is what it says.
    free = FrameFitter(inputs, decoder, paper(steps=15, depth_init="median", camera_height=1.0))
    held = FrameFitter(inputs, decoder, paper(steps=15, depth_init="median", camera_height=1.0, ground_weight=20.0))
    free.run(), held.run()
    free_y, held_y = free.boxes().location[:, 1].detach(), held.boxes().location[:, 1].detach()
    assert ((held_y - 1.0).abs() < (free_y - 1.0).abs() - 0.1).all()
    losses = held.step()
    assert torch.allclose(losses.terms["ground"], (held.boxes().location[:, 1].detach() - 1.0).abs(), atol=0.05)
    assert np.abs(truth.location[:, 1] - 1.0).min() > 0.3


def test_each_loss_term_is_named_once_and_drives_config_record_and_total(decoder, frame):

    inputs, _ = frame
    assert {f"{name}_weight" for name in TERMS} <= {f.name for f in fields(FitConfig)}
    documented = (ROOT / "configs" / "fit.yaml").read_text()
    assert all(f"\n{name}_weight:" in documented for name in TERMS)
    weights = {f"{name}_weight": float(k + 1) for k, name in enumerate(TERMS)}
    fitter = FrameFitter(inputs, decoder, paper(steps=1, **weights))
    losses = fitter.step()
    expected = sum(weights[f"{name}_weight"] * value for name, value in losses.terms.items())
    assert torch.allclose(losses.total, expected)
    record = fitter.run().cars[0].losses
    assert list(record) == [*TERMS, "total"]
    assert set(fitter.timings.seconds) == set(TIMED)


def test_each_car_draws_from_its_own_stream(decoder, frame):
    inputs, _ = frame
    both, second = FrameFitter(inputs, decoder, paper(steps=1)), FrameFitter(inputs, decoder, paper(steps=1), only=[1])
    for name in ("yaw", "shape", "texture"):
        assert torch.equal(getattr(both.variables, name)[1], getattr(second.variables, name)[0])
    assert not torch.equal(both.variables.yaw[0], both.variables.yaw[1])
    assert torch.equal(both.random_draws()[1:], second.random_draws())


def test_learning_rate_decays_over_the_last_steps(decoder, frame):
    inputs, _ = frame
    config = paper(steps=4, decay_fraction=0.5, learning_rate=0.02, final_learning_rate=0.0)
    fitter = FrameFitter(inputs, decoder, config)
    fitter.run()
    # The last step (index 3) is half way down the cosine.
    assert fitter.variables.optimizer.lr == pytest.approx(0.01)
    constant = FrameFitter(inputs, decoder, paper(steps=2))
    constant.run()
    assert constant.variables.optimizer.lr == PAPER.learning_rate
    with pytest.raises(ValueError, match=r"decay_fraction must be in \[0, 1\], got 1.5"):
        paper(decay_fraction=1.5)


def test_hypotheses_on_the_coarse_mesh(decoder, frame):
    from fit.fitter import subgrid_mesh

    inputs, _ = frame
    coarse = subgrid_mesh(decoder, 2)
    assert coarse.faces.shape[0] == decoder.faces.shape[0] // 4 and coarse.vertex_index.max() < decoder.num_verts
    assert subgrid_mesh(decoder, 1).vertex_index is None
    assert subgrid_mesh(decoder, 3).vertex_index is None  # 3 does not divide grid_size - 1 = 16
    with pytest.raises(ValueError, match="hypothesis_mesh_step"):
        paper(hypothesis_mesh_step=0)
    fitter = FrameFitter(inputs, decoder, paper(steps=2, hypothesis_mesh_step=2))
    assert len(fitter.run().labels) == 2 and fitter.chosen is not None


@pytest.fixture(scope="module")
def bundled():
    from prior.weights import load_decoder

    return load_decoder()


# The synthetic frames have no road in their depth maps, so the fits here use no road calibration.
EXACT = {"depth_calibration": "none"}


@pytest.mark.slow
def test_a_long_car_comes_out_long(bundled):
    # A 4.7 m car (the prior's mean is 3.88 m, sigma 0.43 m) turned 57 degrees from side-on,
    # exact mask and depth: the data terms prefer its true length, and the default size prior
    # lets them have it, where the paper's L1 pull holds it at the mean.
    car = decoder_car(bundled, 7, location=[-2.0, 1.6, 14.0], dims=[1.5, 1.75, 4.7], alpha=1.0)
    inputs, truth = make_frame(bundled, [car])
    fitted = fit_frame(inputs, bundled, FitConfig(**EXACT)).labels.dimensions[0]
    assert fitted[2] > 4.35 and abs(fitted[1] - 1.75) < 0.08
    pinned = fit_frame(
        inputs, bundled, FitConfig(**EXACT, dimension_prior="l1", dimension_weight=0.1, size_cue="none", lifter="none")
    )
    assert abs(pinned.labels.dimensions[0, 2] - 3.88) < 0.05


@pytest.mark.slow
def test_cars_seen_side_on_face_the_right_way(bundled):
    # Side-on, a car's bonnet and boot differ in the silhouette and the depth map; two such
    # cars a frame, facing right and left, each must come out within 20 degrees of its heading.
    for seed in (100, 101):
        turn = 0.0 if seed % 2 else math.pi
        cars = [
            decoder_car(bundled, seed, location=[-3.0, 1.6, 13.0], dims=[1.45, 1.7, 4.6], alpha=turn - 0.25),
            decoder_car(bundled, seed + 50, location=[3.5, 1.6, 18.0], dims=[1.5, 1.6, 3.5], alpha=turn + 0.3),
        ]
        inputs, truth = make_frame(bundled, cars, frame_id=f"{seed:06d}", seed=seed)
        fit = fit_frame(inputs, bundled, FitConfig(**EXACT))
        error = angle_difference(fit.labels.rotation_y, truth.rotation_y)
        assert (error < math.radians(20)).all(), np.degrees(error)


@pytest.mark.parametrize("change", [{}, {"hypothesis_depth_loss": "both"}, {"turn_scorer": "image"}])
def test_compiled_scoring_gives_the_render_mesh_fit_and_a_heading_margin(decoder, frame, change):
    inputs, _ = frame
    # The defaults' six hypotheses, scored every step.
    config = FitConfig(steps=6, depth_calibration="none", **change)
    compiled = FrameFitter(inputs, decoder, config)

    class RenderMeshScoring(FrameFitter):
        compiled_scoring = False

    reference = RenderMeshScoring(inputs, decoder, config)
    assert compiled.compiled_scoring and not reference.compiled_scoring
    a, b = compiled.run(), reference.run()
    assert np.array_equal(a.labels.location, b.labels.location) and np.array_equal(
        a.labels.rotation_y, b.labels.rotation_y
    )
    margins = [car.heading_margin for car in a.cars]
    # The scores agree to float32 rounding (float64 sums against torch's float32 reductions).
    assert margins == pytest.approx([car.heading_margin for car in b.cars], rel=1e-4, abs=1e-6)
    assert all(m is None or m >= 0 for m in margins) and any(m is not None for m in margins)
    # The reference stays the path wherever the compiled loop does not apply.
    assert not FrameFitter(inputs, decoder, replace(config, scorer="ssim", turn_scorer="loss")).compiled_scoring
    assert FrameFitter(inputs, decoder, replace(config, depth_loss="centred")).compiled_scoring


@pytest.mark.slow
def test_cars_cut_by_the_image_edge_are_fitted(bundled):
    # Three cars the image cuts, at its left, right and bottom edges, on a level road, with
    # exact mask and depth and the default config: each is fitted within 0.5 m (the car cut at
    # the right, its front out of view, comes out 0.8 m short), and its record names the edges
    # that cut it.
    cars = [
        decoder_car(bundled, 11, location=[-5.2, 1.65, 9.0], dims=[1.5, 1.7, 4.2], alpha=0.2),
        decoder_car(bundled, 12, location=[5.6, 1.65, 10.0], dims=[1.45, 1.65, 4.0], alpha=-0.3),
        decoder_car(bundled, 13, location=[0.2, 1.65, 6.8], dims=[1.5, 1.7, 3.9], alpha=-1.5),
    ]
    inputs, truth = make_frame(bundled, cars, frame_id="000021", road=1.65)
    fit = fit_frame(inputs, bundled, FitConfig())
    assert [car.cut_edges for car in fit.cars] == [("left",), ("right",), ("bottom",)]
    assert all(car.truncated for car in fit.cars)
    errors = np.linalg.norm(fit.labels.location - truth.location, axis=1)
    assert (errors < 0.5).all(), errors


def test_a_stopped_car_takes_no_more_steps(decoder, frame):
    inputs, _ = frame
    # Tolerances nothing misses: every car stops as soon as the window is full.
    loose = FrameFitter(inputs, decoder, paper(steps=10, stop_window=2, stop_move=1e3, stop_turn=180.0, stop_loss=1e3))
    fit = loose.run()
    assert [car.steps for car in fit.cars] == [3, 3] and [car.hypotheses_scored for car in fit.cars] == [3, 3]
    assert loose.stepping.count == 0
    tight = FrameFitter(inputs, decoder, paper(steps=6, stop_window=2, stop_move=0.0, stop_turn=0.0, stop_loss=0.0))
    assert [car.steps for car in tight.run().cars] == [6, 6]
    assert [car.steps for car in FrameFitter(inputs, decoder, paper(steps=4)).run().cars] == [4, 4]
    # With car 0 stopped, a step moves car 1 alone, as a fit of car 1 by itself moves it.
    both = FrameFitter(inputs, decoder, paper(steps=3))
    alone = FrameFitter(inputs, decoder, paper(steps=3), only=[1])
    both.stepping = both.every_car.select(torch.tensor([1]))
    start = [getattr(both.variables, name).detach().clone() for name in ("offset", "depth", "dims", "yaw", "texture")]
    for index in range(3):
        losses, reference = both.step(index), alone.step(index)
        assert torch.allclose(losses.total, reference.total, rtol=1e-4, atol=1e-6)
    for name, before in zip(("offset", "depth", "dims", "yaw", "texture"), start):
        now = getattr(both.variables, name).detach()
        assert torch.equal(now[0], before[0]) and not torch.equal(now[1], before[1])
        assert torch.allclose(now[1], getattr(alone.variables, name).detach()[0], rtol=1e-4, atol=1e-5)
    assert both.steps_taken.tolist() == [0, 3]
    with pytest.raises(ValueError, match="stop_window must be >= 0"):
        paper(stop_window=-1)
    with pytest.raises(ValueError, match="stop_move must be >= 0"):
        paper(stop_move=-0.1)


def test_a_settled_heading_is_scored_only_as_a_check(decoder, frame):
    inputs, _ = frame
    fitter = FrameFitter(inputs, decoder, paper(steps=1, hypothesis_settle=3, hypothesis_settled_every=4))
    fitter.calm[:] = torch.tensor([0, 3])  # car 1 kept its heading three scorings in a row
    assert fitter._to_score(fitter.every_car, 1).tolist() == [0]
    assert fitter._to_score(fitter.every_car, 4).tolist() == [0, 1]  # the check
    # A scoring that keeps the heading with a clear margin counts on; a turn or a small margin opens it.
    fitter._settle(torch.tensor([0, 1]), torch.tensor([0.1, math.pi]), torch.tensor([0.5, 0.5]))
    assert fitter.calm.tolist() == [1, 0]
    fitter._settle(torch.tensor([0]), torch.tensor([0.0]), torch.tensor([0.001]))
    assert fitter.calm.tolist() == [0, 0]
    # With no margin asked, both cars settle after 3 scorings and are scored on every 4th step only.
    settled = FrameFitter(inputs, decoder, paper(steps=12, hypothesis_settle=3, hypothesis_settle_margin=0.0))
    scored = [car.hypotheses_scored for car in settled.run().cars]
    every = [car.hypotheses_scored for car in FrameFitter(inputs, decoder, paper(steps=12)).run().cars]
    assert every == [12, 12] and all(3 <= n < 12 for n in scored)
    with pytest.raises(ValueError, match="hypothesis_settled_every must be >= 1"):
        paper(hypothesis_settled_every=0)


def test_coarse_steps_render_at_the_hypothesis_scale(decoder, frame):
    inputs, _ = frame
    config = paper(steps=3, coarse_steps=1, hypotheses=["h"], hypothesis_scale=0.5, hypothesis_mesh_step=2)
    fitter = FrameFitter(inputs, decoder, config)
    cars = fitter.every_car

    def losses(coarse: bool):
        with torch.no_grad():
            mesh = fitter.scoring_mesh if coarse else None
            unit, textures = fitter._decode(mesh=mesh)  # a coarse step decodes the subgrid's vertices alone
            boxes = fitter.boxes()
            return fitter._render_and_losses(unit, textures, boxes, boxes.ry, 1, cars, coarse, mesh)[0].total

    coarse, fine = losses(True), losses(False)
    assert not torch.allclose(coarse, fine)
    assert torch.allclose(fitter.step(0).total.detach(), coarse)
    fine = losses(False)
    assert torch.allclose(fitter.step(1).total.detach(), fine)
    with pytest.raises(ValueError, match="coarse_steps must be >= 0"):
        paper(coarse_steps=-2)


def test_a_ranging_map_starts_at_the_map_not_the_lifter(decoder, frame):
    inputs, _ = frame
    config = paper(steps=1, lifter="bundled")
    dense = FrameFitter(inputs, decoder, config)
    assert dense.lifted is not None and dense.road_choice["start"] == "the lifter's boxes"
    scan = np.zeros_like(inputs.depth)  # a LiDAR-like map: every 20th pixel measured
    scan.reshape(-1)[::20] = inputs.depth.reshape(-1)[::20]
    sparse = FrameFitter(replace(inputs, depth=scan), decoder, config)
    assert sparse.lifted is None and sparse.road_choice["start"].startswith("the depth map (a ranging map")
    assert "start" not in FrameFitter(inputs, decoder, paper(steps=1)).road_choice  # no lifter asked
