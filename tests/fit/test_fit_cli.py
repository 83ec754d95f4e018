import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from fit.fit_cli import main
from prior.decoder import Decoder, DecoderConfig
from prior.weights import save_decoder

from .synthetic_frame import make_frame, two_cars, write_frame

ROOT = Path(__file__).resolve().parents[2]
SMALL = DecoderConfig(texture_size=16, texture_widths=(8, 8, 4), shape_widths=(32, 64))


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("kitti")
    torch.manual_seed(0)
    decoder = Decoder(SMALL).eval()
    weights = save_decoder(decoder, root / "decoder.safetensors")
    ids = []
    for k in range(4):
        inputs, labels = make_frame(decoder, two_cars(decoder, seed=k)[: 1 + k % 2], frame_id=f"{k:06d}", seed=k)
        write_frame(root / "training", inputs, labels)
        ids.append(inputs.frame_id)
    (root / "val.txt").write_text("".join(f"{i}\n" for i in ids))
    (root / "fast.yaml").write_text(yaml.safe_dump({"steps": 3}))
    return root, weights


def argv(root, weights, out, *extra):
    training = root / "training"
    return ["--kitti-root", str(training), "--split", str(root / "val.txt"), "--detections", str(training / "detections"),
            "--depth", str(training / "depth"), "--out", str(out), "--weights", str(weights), "--config", str(root / "fast.yaml"),
            "--no-progress", *extra]


def outputs(out: Path) -> dict:
    return {p.name: p.read_text() for p in sorted((out / "data").glob("*.txt"))}


def test_fits_a_split_and_resumes(dataset, tmp_path, capsys):
    root, weights = dataset
    out = tmp_path / "out"
    assert main(argv(root, weights, out, "--max-frames", "2")) == 0
    assert len(outputs(out)) == 2
    assert main(argv(root, weights, out, "--viz")) == 0
    assert "2 already done, 2 to fit" in capsys.readouterr().out
    labels = outputs(out)
    assert len(labels) == 4 and all(text.count("Car") in (1, 2) for text in labels.values())
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == 4 and summary["cars"] == 6 and summary["failures"] == 0
    record = json.loads((out / "frames" / "000001.json").read_text())
    assert len(record["cars"][0]["variables"]["shape"]) == 8
    assert (out / "viz" / "000003.png").is_file() and (out / "viz" / "000003_bev.png").is_file()
    assert (out / "viz" / "000003.glb").is_file()


def test_two_shards_equal_one_run(dataset, tmp_path):
    root, weights = dataset
    assert main(argv(root, weights, tmp_path / "one")) == 0
    assert main(argv(root, weights, tmp_path / "two", "--shard", "0/2")) == 0
    assert main(argv(root, weights, tmp_path / "two", "--shard", "1/2")) == 0
    assert outputs(tmp_path / "one") == outputs(tmp_path / "two")


def test_kill_9_loses_only_the_frame_in_flight(dataset, tmp_path):
    root, weights = dataset
    slow = root / "slow.yaml"
    slow.write_text(yaml.safe_dump({"steps": 40}))
    reference = tmp_path / "reference"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    command = [sys.executable, "-m", "fit.fit_cli", *argv(root, weights, tmp_path / "killed")]
    command[command.index("--config") + 1] = str(slow)
    process = subprocess.Popen(command, env=env, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and len(list((tmp_path / "killed" / "data").glob("*.txt"))) < 1:
        time.sleep(0.05)
    process.send_signal(signal.SIGKILL)
    process.wait()
    partial = outputs(tmp_path / "killed")
    assert 1 <= len(partial) < 4
    assert not list((tmp_path / "killed").rglob(".*tmp*"))  # no half-written file is left visible
    done = subprocess.run(command, env=env, cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    straight = [*argv(root, weights, reference)]
    straight[straight.index("--config") + 1] = str(slow)
    assert main(straight) == 0
    assert outputs(tmp_path / "killed") == outputs(reference)


def test_bad_frames_go_to_errors_jsonl_and_the_run_goes_on(dataset, tmp_path, capsys):
    root, weights = dataset
    bad = tmp_path / "bad"
    import shutil

    shutil.copytree(root / "training", bad)
    (bad / "image_2" / "000000.png").write_bytes(b"not a png")
    np.save(bad / "depth" / "000001.npy", np.zeros((10, 10), np.float32) + 5)
    (bad / "calib" / "000002.txt").unlink()
    np.save(bad / "depth" / "000003.npy", np.full((160, 480), np.nan, np.float32))
    args = argv(root, weights, tmp_path / "out")
    for flag, value in (("--kitti-root", bad), ("--detections", bad / "detections"), ("--depth", bad / "depth")):
        args[args.index(flag) + 1] = str(value)
    assert main(args) == 1
    errors = [json.loads(line) for line in (tmp_path / "out" / "errors.jsonl").read_text().splitlines()]
    reasons = {e["frame"]: e["error"] for e in errors}
    assert "not a readable image" in reasons["000000"]
    assert "depth map 000001 is (10, 10) but the image is (160, 480)" in reasons["000001"]
    assert "no such calibration file" in reasons["000002"]
    assert "no valid (finite, positive) value" in reasons["000003"]
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["failures"] == 4
    assert "failed frames are listed in" in capsys.readouterr().err


def test_an_unexpected_error_in_one_frame_is_recorded_and_the_run_goes_on(dataset, tmp_path, monkeypatch):
    import fit.fitter

    root, weights = dataset
    real = fit.fitter.fit_frame

    def flaky(inputs, *args, **kwargs):
        if inputs.frame_id == "000001":
            raise RuntimeError("renderer exploded\nsecond line")
        return real(inputs, *args, **kwargs)

    monkeypatch.setattr(fit.fitter, "fit_frame", flaky)  # fit-kitti imports it when it runs
    assert main(argv(root, weights, tmp_path / "out")) == 1
    errors = [json.loads(line) for line in (tmp_path / "out" / "errors.jsonl").read_text().splitlines()]
    assert [e["frame"] for e in errors] == ["000001"]
    assert errors[0]["error"] == "internal error, please report it: RuntimeError: renderer exploded"
    assert "Traceback" in errors[0]["traceback"] and "flaky" in errors[0]["traceback"]
    assert sorted(outputs(tmp_path / "out")) == ["000000.txt", "000002.txt", "000003.txt"]


@pytest.mark.parametrize("change, message", [
    (("--split", "none.txt"), "--split {}: no such file"),
    (("--weights", "none.safetensors"), "no such weights file"),
    (("--shard", "2/2"), "--shard I/N needs 0 <= I < N, got '2/2'"),
    (("--device", "tpu"), "--device must be cpu or cuda, got 'tpu'"),
    (("--max-frames", "0"), "--max-frames must be >= 1, got 0"),
])
def test_command_line_errors_are_one_line(dataset, tmp_path, capsys, change, message):
    root, weights = dataset
    args = argv(root, weights, tmp_path / "out")
    flag, value = change
    value = str(tmp_path / value) if value.endswith((".txt", ".safetensors")) else value
    if flag in args:
        args[args.index(flag) + 1] = value
    else:
        args += [flag, value]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("fit-kitti: error: ") and len(err.splitlines()) == 1
    assert message.format(value) in err
