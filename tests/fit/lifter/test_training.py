"""train-lifter, lift-kitti and fit-kitti --lifter end to end on a tiny fitted set without label_2."""

import json
import shutil

import pytest
import torch
import yaml
from safetensors.torch import load_file

import data_tools.kitti
from fit.commands.fit_kitti import main as fit_kitti
from fit.commands.lift_kitti import main as lift_kitti
from fit.commands.train_lifter import main as train_lifter
from fit.lifter.examples import run_examples, weigh
from fit.lifter.training import LifterTrainConfig, load_config
from prior.decoder import Decoder, DecoderConfig
from prior.weights import save_decoder

from tests.fit.synthetic_frame import write_frames

SMALL = DecoderConfig(texture_size=16, texture_widths=(8, 8, 4), shape_widths=(32, 64))
TINY = ["crop_size=16", "width=2", "bins=4", "batch=8", "log_every=1", "eval_every=2", "checkpoint_every=2"]


def inputs(root, out):
    training = root / "training"
    return [
        "--kitti-root", str(training), "--split", str(root / "val.txt"), "--detections", str(training / "detections"),
        "--depth", str(training / "depth"), "--out", str(out), "--no-progress",
    ]  # fmt: skip


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """A fit-kitti run of 4 frames (6 cars) whose KITTI root has no label_2 at all."""
    root = tmp_path_factory.mktemp("lifter")
    torch.manual_seed(0)
    weights = save_decoder(Decoder(SMALL).eval(), root / "decoder.safetensors")
    ids = write_frames(root / "training", Decoder(SMALL).eval(), 4, lambda k: 1 + k % 2)
    shutil.rmtree(root / "training" / "label_2")
    (root / "val.txt").write_text("".join(f"{i}\n" for i in ids))
    (root / "fast.yaml").write_text(yaml.safe_dump({"steps": 2}))
    run = root / "fits"
    assert fit_kitti([*inputs(root, run), "--weights", str(weights), "--config", str(root / "fast.yaml"),
                      "--workers", "1"]) == 0  # fmt: skip
    return root, run, weights


def never_read_label_2(monkeypatch):
    real = data_tools.kitti.read_labels

    def guarded(path, *args, **kwargs):
        assert "label_2" not in str(path), f"read {path}"
        return real(path, *args, **kwargs)

    monkeypatch.setattr(data_tools.kitti, "read_labels", guarded)


@pytest.mark.slow
def test_lifter_trains_on_fits_and_lifts_frames(fitted, tmp_path, monkeypatch, capsys):
    root, run, weights = fitted
    never_read_label_2(monkeypatch)
    model = tmp_path / "lifter"
    assert train_lifter(["--fits", str(run), "--out", str(model), "--set", *TINY, "max_steps=3",
                         "--no-progress"]) == 0  # fmt: skip
    assert (model / "lifter.safetensors").is_file() and (model / "lifter.json").is_file()
    assert "held out" in (model / "train.log").read_text() or json.loads((model / "split.json").read_text())
    lifted = tmp_path / "lifted"
    args = [*inputs(root, lifted), "--weights", str(model / "lifter.safetensors")]
    assert lift_kitti(args) == 0
    summary = json.loads((lifted / "summary.json").read_text())
    assert summary["frames"] == 4 and summary["cars"] == 6 and summary["seconds_per_frame"] > 0
    record = json.loads((lifted / "frames" / "000001.json").read_text())
    car = record["cars"][0]
    assert car["hypothesis"] == "lifter" and set(car["lifter"]["sigma"]) == {
        "offset_u", "offset_v", "log_z", "log_h", "log_w", "log_l",
    }  # fmt: skip
    assert 0 <= car["lifter"]["flip"] <= 1
    assert (lifted / "report.html").is_file() and len(list((lifted / "data").glob("*.txt"))) == 4
    capsys.readouterr()
    assert lift_kitti(args) == 0  # a rerun keeps what is done
    assert "4 already done, 0 to lift" in capsys.readouterr().out
    assert lift_kitti([*inputs(root, tmp_path / "x"), "--weights", str(tmp_path / "none.safetensors")]) == 2
    assert (
        capsys.readouterr().err.strip() == f"lift-kitti: error: {tmp_path / 'none.safetensors'}: no such weights file"
    )
    assert not (tmp_path / "x").exists()  # refused before OUT gets a file
    # fit-kitti starts its cars at the lifter's boxes and says so in each car's record
    started = tmp_path / "started"
    assert fit_kitti([*inputs(root, started), "--weights", str(weights), "--config", str(root / "fast.yaml"),
                      "--workers", "1", "--lifter", str(model / "lifter.safetensors")]) == 0  # fmt: skip
    record = json.loads((started / "frames" / "000001.json").read_text())
    assert record["cars"][0]["lifter"]["sigma"]["log_z"] > 0
    manifest = json.loads((started / "manifest.json").read_text())
    assert manifest["config"]["lifter"].endswith("lifter.safetensors") and manifest["options"]["lifter_sha256"]


@pytest.mark.slow
def test_resume_continues_exactly(fitted, tmp_path):
    _, run, _ = fitted
    straight, resumed = tmp_path / "straight", tmp_path / "resumed"
    assert train_lifter(["--fits", str(run), "--out", str(straight), "--set", *TINY, "max_steps=4",
                         "--no-progress"]) == 0  # fmt: skip
    assert train_lifter(["--fits", str(run), "--out", str(resumed), "--set", *TINY, "max_steps=4",
                         "--max-steps", "2", "--no-progress"]) == 0  # fmt: skip
    assert train_lifter(["--fits", str(run), "--out", str(resumed), "--set", *TINY, "max_steps=4",
                         "--resume", "--no-progress"]) == 0  # fmt: skip
    assert "resumed from step 2" in (resumed / "train.log").read_text()
    a, b = load_file(straight / "lifter.safetensors"), load_file(resumed / "lifter.safetensors")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.slow
def test_examples_are_the_fitted_cars_weighed_by_their_confidence(fitted):
    _, run, _ = fitted
    examples = run_examples([run], 16, jitters=2)
    assert len(examples) == 12 and examples.crops.shape == (12, 16, 16, 6)  # 6 fitted cars, 2 crops each
    cars = [c for f in sorted((run / "frames").glob("*.json")) for c in json.loads(f.read_text())["cars"]]
    assert sorted(examples.weight[::2].tolist()) == pytest.approx(sorted(c["score_3d"] for c in cars))
    assert len(set(examples.frame.tolist())) == 4
    assert (weigh(examples.weight, "filter", 1.01) == 0).all()


def test_bad_inputs_are_refused_in_one_line(tmp_path, capsys):
    assert train_lifter(["--fits", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert "not a fit-kitti output folder (no manifest.json)" in capsys.readouterr().err
    with pytest.raises(ValueError, match="weighting must be one of confidence, none, filter, got 'best'"):
        load_config(None, {"weighting": "best"})
    with pytest.raises(ValueError, match="unknown"):
        LifterTrainConfig.from_dict({"stepz": 3})
    with pytest.raises(ValueError, match="held_out_fraction must be in"):
        LifterTrainConfig(held_out_fraction=0.9)


@pytest.mark.slow
def test_a_second_run_into_a_trained_folder_needs_resume(fitted, tmp_path, capsys):
    _, run, _ = fitted
    out = tmp_path / "model"
    assert train_lifter(["--fits", str(run), "--out", str(out), "--set", *TINY, "max_steps=1", "--no-progress"]) == 0
    capsys.readouterr()
    assert train_lifter(["--fits", str(run), "--out", str(out), "--set", *TINY, "max_steps=1", "--no-progress"]) == 2
    assert "holds a checkpoint already; pass --resume" in capsys.readouterr().err
    assert train_lifter(["--fits", str(run), "--out", str(out), "--set", *TINY, "max_steps=2", "width=4",
                         "--resume", "--no-progress"]) == 2  # fmt: skip
    assert "width differ" in capsys.readouterr().err


@pytest.mark.slow
def test_two_processes_under_torchrun_train_one_lifter(fitted, tmp_path):
    import os
    import subprocess
    import sys
    from pathlib import Path

    _, run, _ = fitted
    out = tmp_path / "ddp"
    root = Path(__file__).resolve().parents[3]
    command = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", "--master_port=29531",
               "-m", "fit.commands.train_lifter", "--fits", str(run), "--out", str(out), "--set", *TINY,
               "max_steps=3", "--no-progress"]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(root)}
    done = subprocess.run(command, cwd=root, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    state = torch.load(out / "checkpoint.pt", weights_only=True)
    assert state["step"] == 3 and (out / "lifter.safetensors").is_file()
    assert "12 training examples" in (out / "train.log").read_text()  # written once, by rank 0
    assert (out / "train.log").read_text().count("training examples") == 1
