import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
import yaml

from prior.encoder import Codes
from prior.train import (
    TrainConfig,
    TrainingError,
    draw_batch,
    latent_match_loss,
    learning_rate_at,
    load_config,
    table_codes,
    train,
)
from prior.views import ViewsError, list_view_files, load_views, split_models
from prior.weights import load_decoder

from tests.prior.fake_views import write_fake_views

pytestmark = pytest.mark.slow  # fits or trains for real: `pytest -m 'not slow'` leaves it out

ROOT = Path(__file__).resolve().parents[2]
TINY = {
    "decoder": {"grid_size": 5, "texture_size": 8, "texture_widths": [4, 4], "shape_widths": [16]},
    "image_size": 16,
    "batch_models": 4,
    "views_per_model": 2,
    "max_steps": 8,
    "silhouette_scales": [1, 2],
    "held_out_fraction": 0.3,
    "log_every": 2,
    "eval_every": 4,
    "eval_models": 4,
    "checkpoint_every": 2,
    "sphere_samples": 8,
    "decay_steps": 0,
    "free_latent_steps": 0,
}


@pytest.fixture(scope="module")
def views_dir(tmp_path_factory):
    return write_fake_views(tmp_path_factory.mktemp("views"), models=8, views=4, size=32)


def write_config(path: Path, **overrides) -> Path:
    path.write_text(yaml.safe_dump({**TINY, **overrides}))
    return path


def test_bundled_configs_load_strictly(tmp_path):
    cpu = load_config(ROOT / "configs" / "prior_cpu.yaml")
    paper = load_config(ROOT / "configs" / "prior_paper.yaml")
    assert cpu == TrainConfig() == load_config()  # the base config documents the defaults
    assert cpu.decoder.texture_size == 16 and paper.decoder.texture_size == 128
    assert paper.decoder.latent_size == cpu.decoder.latent_size  # a partial decoder block keeps the other keys
    assert (
        load_config(None, {"decoder": {"texture_size": 32, "texture_widths": [32, 32, 16, 8]}}).decoder.texture_size
        == 32
    )
    bad = tmp_path / "bad.yaml"
    bad.write_text("image_size: 64\nimage_sise: 32\n")
    with pytest.raises(ValueError, match="bad.yaml: unknown key 'image_sise'"):
        load_config(bad)
    bad.write_text("batch_models: lots\n")
    with pytest.raises(ValueError, match="batch_models must be an integer, got 'lots'"):
        load_config(bad)
    bad.write_text("decoder: [1,\n")
    with pytest.raises(ValueError, match="bad.yaml: not valid YAML at line"):
        load_config(bad)


def test_split_is_seeded_and_stable():
    ids = [f"m{i}" for i in range(200)]
    train_ids, held = split_models(ids, 0.1, 0)
    assert 8 <= len(held) <= 35 and set(train_ids).isdisjoint(held)
    assert split_models(ids, 0.1, 0) == (train_ids, held)
    # Adding models never moves an existing one.
    _, held_more = split_models(ids + [f"n{i}" for i in range(50)], 0.1, 0)
    assert set(held) <= set(held_more)


def test_views_reader_resizes_and_checks(views_dir, tmp_path):
    files = list_view_files([views_dir])
    views = load_views(files, 16)
    assert views.rgb.shape == (8, 4, 16, 16, 3) and views.alpha.shape == (8, 4, 16, 16)
    assert views.K[0, 0, 0, 0] == pytest.approx(1.5 * 16) and views.K[0, 0, 0, 2] == pytest.approx(7.5)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ViewsError, match=r"--data .*empty: no index.json \(not a render-views output folder\)"):
        list_view_files([empty])
    (empty / "index.json").write_text(json.dumps({"format_version": 7, "models": []}))
    with pytest.raises(ViewsError, match="render-views format version 7, expected 1"):
        list_view_files([empty])
    (empty / "index.json").write_text(json.dumps({"format_version": 1, "models": []}))
    with pytest.raises(ViewsError, match="holds no rendered models"):
        list_view_files([empty])


def test_batches_depend_on_the_step_only_and_shard_by_rank(views_dir):
    views = load_views(list_view_files([views_dir]), 16)
    config = TrainConfig.from_dict(TINY)
    a, _ = draw_batch(views, config, 5)
    b, _ = draw_batch(views, config, 5)
    c, _ = draw_batch(views, config, 6)
    assert torch.equal(a.target_rgb, b.target_rgb) and not torch.equal(a.target_rgb, c.target_rgb)
    r0, _ = draw_batch(views, config, 5, rank=0, world_size=2)
    r1, _ = draw_batch(views, config, 5, rank=1, world_size=2)
    assert r0.images.shape[0] == r1.images.shape[0] == 2
    assert torch.equal(torch.cat([r0.images, r1.images]).sort(0).values, a.images.sort(0).values)
    # The first target view of each model is the encoded view.
    assert torch.equal(a.target_rgb[:: config.views_per_model], a.images)


def test_training_lowers_the_loss_and_writes_everything(views_dir, tmp_path):
    config = TrainConfig.from_dict({**TINY, "max_steps": 30, "learning_rate": 0.003, "eval_every": 30})
    result = train(config, [views_dir], tmp_path, progress=False)
    log = (tmp_path / "train.log").read_text().splitlines()
    losses = [float(line.split()[3]) for line in log if line.startswith("step") and " total " in line]
    assert losses[-1] < losses[0]
    assert result["step"] == 30 and 0 < result["iou"] <= 1
    assert {p.name for p in tmp_path.iterdir()} >= {
        "checkpoint.pt",
        "decoder.safetensors",
        "decoder.json",
        "split.json",
        "train.log",
        "tensorboard",
    }
    decoder = load_decoder(tmp_path / "decoder.safetensors")
    assert decoder.info["step"] == 30
    with pytest.raises(TrainingError, match="holds a checkpoint already; pass --resume"):
        train(config, [views_dir], tmp_path, progress=False)


def test_nan_loss_stops_and_keeps_the_last_good_checkpoint(views_dir, tmp_path, monkeypatch):
    config = TrainConfig.from_dict(TINY)
    train(config, [views_dir], tmp_path, progress=False, max_steps=4)
    good = (tmp_path / "checkpoint.pt").read_bytes()
    import prior.train as module

    real = module.compute_losses

    def poisoned(*args, **kwargs):
        losses = real(*args, **kwargs)
        return module.StepLosses(
            losses.total * float("nan"),
            losses.silhouette,
            losses.colour,
            losses.smoothness,
            losses.normal,
            losses.sphere,
        )

    monkeypatch.setattr(module, "compute_losses", poisoned)
    with pytest.raises(
        TrainingError,
        match=r"loss is not finite at step 4; stopping \(the last good checkpoint .*checkpoint.pt is kept\)",
    ):
        train(config, [views_dir], tmp_path, resume=True, progress=False)
    assert (tmp_path / "checkpoint.pt").read_bytes() == good


def _command(config: Path, views: Path, out: Path, *extra: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "prior.train_cli",
        "--config",
        str(config),
        "--data",
        str(views),
        "--out",
        str(out),
        "--no-progress",
        *extra,
    ]


def _env() -> dict:
    return {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}


def test_kill_9_and_resume_equals_an_uninterrupted_run(views_dir, tmp_path):
    config = write_config(tmp_path / "c.yaml", max_steps=12, checkpoint_every=1, eval_every=100)
    straight, killed = tmp_path / "straight", tmp_path / "killed"
    subprocess.run(_command(config, views_dir, straight), check=True, env=_env(), cwd=ROOT, capture_output=True)
    process = subprocess.Popen(
        _command(config, views_dir, killed), env=_env(), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    deadline = time.time() + 120
    while time.time() < deadline:
        log = killed / "train.log"
        if log.is_file() and "step 6 " in log.read_text():
            break
        time.sleep(0.05)
    process.send_signal(signal.SIGKILL)
    process.wait()
    state = torch.load(killed / "checkpoint.pt", weights_only=True)
    assert 0 < state["step"] < 12  # really interrupted mid-way, with an intact checkpoint
    done = subprocess.run(
        _command(config, views_dir, killed, "--resume"), env=_env(), cwd=ROOT, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    a = torch.load(straight / "checkpoint.pt", weights_only=True)["model"]
    b = torch.load(killed / "checkpoint.pt", weights_only=True)["model"]
    assert a.keys() == b.keys()
    for key in a:
        assert torch.allclose(a[key].float(), b[key].float(), atol=1e-6), key


def test_command_line_errors_are_one_line(views_dir, tmp_path, capsys):
    from prior.train_cli import main

    config = write_config(tmp_path / "c.yaml")
    empty = tmp_path / "empty"
    empty.mkdir()
    cases = [
        (
            ["--config", str(config), "--data", str(empty), "--out", str(tmp_path / "o1")],
            f"--data {empty}: no index.json",
        ),
        (
            ["--config", str(tmp_path / "none.yaml"), "--data", str(views_dir), "--out", str(tmp_path / "o2")],
            "no such file",
        ),
        (["--config", str(config), "--data", str(views_dir), "--out", str(config)], "exists and is not a folder"),
        (
            ["--config", str(config), "--data", str(views_dir), "--out", str(tmp_path / "o3"), "--max-steps", "0"],
            "--max-steps must be >= 1",
        ),
        (
            ["--config", str(config), "--data", str(views_dir), "--out", str(tmp_path / "o4"), "--threads", "0"],
            "--threads must be >= 1, got 0",
        ),
    ]
    for argv, message in cases:
        assert main(argv) == 2
        assert message in capsys.readouterr().err


def test_two_process_ddp_ends_with_identical_weights(views_dir, tmp_path):
    # Both phases: the encoder's (DDP) and the free latents' (gradients averaged by hand).
    config = write_config(tmp_path / "c.yaml", max_steps=4, free_latent_steps=2, eval_every=100)
    worker = Path(__file__).with_name("ddp_worker.py")
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--nproc_per_node=2",
            "--master_port=29517",
            str(worker),
            str(config),
            str(views_dir),
            str(tmp_path / "out"),
        ],
        env=_env(),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    a = torch.load(tmp_path / "out" / "rank0.pt", weights_only=True)
    b = torch.load(tmp_path / "out" / "rank1.pt", weights_only=True)
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key
    initial = torch.load(tmp_path / "out" / "initial.pt", weights_only=True)
    assert not torch.equal(initial["decoder.base"], a["decoder.base"])  # training moved the weights


def test_learning_rate_holds_then_decays_along_a_half_cosine():
    config = TrainConfig(
        max_steps=100, decay_steps=40, learning_rate=1e-3, final_learning_rate=1e-4, free_latent_steps=1
    )
    rates = [learning_rate_at(s, config) for s in range(101)]
    assert rates[0] == rates[60] == 1e-3
    assert rates[80] == pytest.approx(5.5e-4) and rates[100] == pytest.approx(1e-4)
    assert all(a >= b for a, b in zip(rates, rates[1:]))
    assert (
        learning_rate_at(50, TrainConfig(max_steps=100, decay_steps=1, free_latent_steps=1, learning_rate=2e-4)) == 2e-4
    )
    with pytest.raises(ValueError, match=r"decay_steps must be in \[0, 100\], got 101"):
        TrainConfig(max_steps=100, decay_steps=101)


def test_resume_may_extend_the_run_and_its_schedule_but_nothing_else(views_dir, tmp_path):
    train(TrainConfig.from_dict(TINY), [views_dir], tmp_path, progress=False, max_steps=4)
    longer = TrainConfig.from_dict({**TINY, "max_steps": 6, "decay_steps": 2, "final_learning_rate": 0.0})
    result = train(longer, [views_dir], tmp_path, resume=True, progress=False)
    assert result["step"] == 6
    log = (tmp_path / "train.log").read_text()
    assert "resumed from step 4 (max_steps 8 -> 6; decay_steps 0 -> 2; final_learning_rate 1e-05 -> 0.0)" in log
    last = [line for line in log.splitlines() if line.startswith("step 6 total")][-1]
    assert last.endswith(f"lr {learning_rate_at(5, longer):.3g}")
    other = TrainConfig.from_dict({**TINY, "max_steps": 8, "learning_rate": 0.01})
    with pytest.raises(TrainingError, match=r"checkpoint.pt: was written with another config \(learning_rate differ\)"):
        train(other, [views_dir], tmp_path, resume=True, progress=False)


def test_free_latent_phase_trains_a_table_and_resumes_exactly(views_dir, tmp_path):
    config = TrainConfig.from_dict(
        {**TINY, "max_steps": 8, "free_latent_steps": 5, "learning_rate": 0.003, "latent_learning_rate": 0.05}
    )
    straight = train(config, [views_dir], tmp_path / "straight", progress=False)
    assert straight["step"] == 8
    log = (tmp_path / "straight" / "train.log").read_text()
    assert "step 3: free latents from here on (" in log
    state = torch.load(tmp_path / "straight" / "checkpoint.pt", weights_only=True)
    train_models = len(json.loads((tmp_path / "straight" / "split.json").read_text())["train"])
    assert state["latents"].shape == (train_models, 2 * config.decoder.latent_size)
    # The rows moved away from the encoder's unit-norm start.
    assert not torch.allclose(state["latents"].norm(dim=1), torch.ones(train_models), atol=1e-4)
    assert all(
        " latent_match " in line
        for line in log.splitlines()
        if line.startswith(("step 4 total", "step 6 total", "step 8 total"))
    )
    # Stopped inside the phase and resumed: the same weights and the same table.
    train(config, [views_dir], tmp_path / "split", progress=False, max_steps=5)
    assert "latents" in torch.load(tmp_path / "split" / "checkpoint.pt", weights_only=True)
    train(config, [views_dir], tmp_path / "split", resume=True, progress=False)
    resumed = torch.load(tmp_path / "split" / "checkpoint.pt", weights_only=True)
    assert torch.allclose(resumed["latents"], state["latents"], atol=1e-6)
    for key in state["model"]:
        assert torch.allclose(resumed["model"][key].float(), state["model"][key].float(), atol=1e-6), key
    # A changed latent rate takes effect on resume inside the phase (not the saved optimiser's).
    faster = TrainConfig.from_dict({**config.to_dict(), "max_steps": 9, "latent_learning_rate": 0.2})
    train(faster, [views_dir], tmp_path / "split", resume=True, progress=False)
    assert (
        torch.load(tmp_path / "split" / "checkpoint.pt", weights_only=True)["latent_optimizer"]["param_groups"][0]["lr"]
        == 0.2
    )


def test_free_latent_phase_can_be_added_to_a_finished_run(views_dir, tmp_path):
    train(TrainConfig.from_dict(TINY), [views_dir], tmp_path, progress=False)
    longer = TrainConfig.from_dict({**TINY, "max_steps": 10, "free_latent_steps": 2, "decay_steps": 2})
    assert train(longer, [views_dir], tmp_path, resume=True, progress=False)["step"] == 10
    log = (tmp_path / "train.log").read_text()
    assert "free_latent_steps 0 -> 2" in log and "step 8: free latents from here on" in log
    with pytest.raises(ValueError, match=r"free_latent_steps must be in \[0, 8\], got 9"):
        TrainConfig.from_dict({**TINY, "free_latent_steps": 9})
    with pytest.raises(ValueError, match="latent_learning_rate must be >= 0, got -1"):
        TrainConfig.from_dict({**TINY, "latent_learning_rate": -1})


def test_table_codes_are_unit_rows_with_a_sparse_gradient_on_the_batch_only():
    table = torch.nn.Parameter(torch.tensor([[3.0, 4.0, 0.0, 2.0], [1.0, 0.0, 0.0, 1.0], [0.0, 2.0, 5.0, 0.0]]))
    codes = table_codes(table, torch.tensor([2, 0]))
    assert torch.allclose(codes.shape, torch.tensor([[0.0, 1.0], [0.6, 0.8]]))
    assert torch.allclose(codes.texture, torch.tensor([[1.0, 0.0], [0.0, 1.0]]))
    (codes.shape.sum() + codes.texture.sum()).backward()
    assert table.grad.is_sparse
    assert set(table.grad.coalesce().indices()[0].tolist()) == {0, 2}  # row 1 was not in the batch


def test_latent_match_loss_is_the_cosine_distance_and_moves_only_the_prediction():
    target = Codes(
        shape=torch.tensor([[1.0, 0.0]], requires_grad=True), texture=torch.tensor([[0.0, 1.0]], requires_grad=True)
    )
    assert float(latent_match_loss(target, target).detach()) == 0.0
    predicted = Codes(
        shape=torch.tensor([[-1.0, 0.0]], requires_grad=True), texture=torch.tensor([[1.0, 0.0]], requires_grad=True)
    )
    loss = latent_match_loss(predicted, target)
    assert float(loss.detach()) == pytest.approx(3.0)  # opposite shape (2) + orthogonal texture (1)
    loss.backward()
    assert target.shape.grad is None and predicted.shape.grad is not None
