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

from fit.commands.fit_kitti import main
from prior.decoder import Decoder, DecoderConfig
from prior.weights import save_decoder

from tests.fit.synthetic_frame import write_frames

ROOT = Path(__file__).resolve().parents[3]
SMALL = DecoderConfig(texture_size=16, texture_widths=(8, 8, 4), shape_widths=(32, 64))


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("kitti")
    torch.manual_seed(0)
    decoder = Decoder(SMALL).eval()
    weights = save_decoder(decoder, root / "decoder.safetensors")
    ids = write_frames(root / "training", decoder, 4, lambda k: 1 + k % 2)
    (root / "val.txt").write_text("".join(f"{i}\n" for i in ids))
    (root / "fast.yaml").write_text(yaml.safe_dump({"steps": 3}))
    return root, weights


def argv(root, weights, out, *extra):
    training = root / "training"
    return [
        "--kitti-root",
        str(training),
        "--split",
        str(root / "val.txt"),
        "--detections",
        str(training / "detections"),
        "--depth",
        str(training / "depth"),
        "--out",
        str(out),
        "--weights",
        str(weights),
        "--config",
        str(root / "fast.yaml"),
        "--no-progress",
        "--workers",
        "1",
        *extra,
    ]


def outputs(out: Path) -> dict:
    return {p.name: p.read_text() for p in sorted((out / "data").glob("*.txt"))}


@pytest.mark.slow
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
    assert 0 < summary["start_up_seconds"] < 120  # reported apart from the seconds a frame
    assert sum(summary["mask_offsets"].values()) == 6  # exact masks: each kept, or moved by a pixel at most
    assert set(summary["mask_offsets"]) <= {"-1", "0", "1"}
    record = json.loads((out / "frames" / "000001.json").read_text())
    assert record["cars"][0]["mask_offset_px"] in (-1, 0, 1)
    assert len(record["cars"][0]["variables"]["shape"]) == 8
    assert (out / "viz" / "000003.png").is_file() and (out / "viz" / "000003_bev.png").is_file()
    assert (out / "viz" / "000003.glb").is_file()


@pytest.mark.slow
def test_two_shards_equal_one_run(dataset, tmp_path):
    root, weights = dataset
    assert main(argv(root, weights, tmp_path / "one")) == 0
    assert main(argv(root, weights, tmp_path / "two", "--shard", "0/2")) == 0
    assert main(argv(root, weights, tmp_path / "two", "--shard", "1/2")) == 0
    assert outputs(tmp_path / "one") == outputs(tmp_path / "two")


@pytest.mark.slow
def test_workers_fit_the_labels_of_one_process_and_report_once(dataset, tmp_path, capsys):
    root, weights = dataset
    assert main(argv(root, weights, tmp_path / "one")) == 0
    capsys.readouterr()
    workers = argv(root, weights, tmp_path / "two")
    workers[workers.index("--workers") + 1] = "2"  # two one-thread child processes, --shard 0/2 and 1/2
    assert main([*workers, "--overwrite"]) == 0
    printed = capsys.readouterr().out
    assert printed.count("4 of 4 frames fitted") == 1 and "report:" in printed
    assert outputs(tmp_path / "one") == outputs(tmp_path / "two")
    summary = json.loads((tmp_path / "two" / "summary.json").read_text())
    assert summary["frames"] == 4 and summary["failures"] == 0


@pytest.mark.slow
def test_kill_9_loses_only_the_frame_in_flight(dataset, tmp_path):
    root, weights = dataset
    slow = root / "slow.yaml"
    slow.write_text(yaml.safe_dump({"steps": 40}))
    reference = tmp_path / "reference"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    command = [sys.executable, "-m", "fit.commands.fit_kitti", *argv(root, weights, tmp_path / "killed")]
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


@pytest.mark.parametrize(
    "change, message",
    [
        (("--split", "none.txt"), "--split {}: no such file"),
        (("--weights", "none.safetensors"), "no such weights file"),
        (("--shard", "2/2"), "--shard I/N needs 0 <= I < N, got '2/2'"),
        (("--device", "tpu"), "--device must be cpu or cuda, got 'tpu'"),
        (("--max-frames", "0"), "--max-frames must be >= 1, got 0"),
        (("--threads", "0"), "--threads must be >= 1, got 0"),
    ],
)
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


@pytest.mark.parametrize("key", ["heading_cue", "size_cue"])
def test_a_missing_cue_file_stops_the_run_before_any_frame(dataset, tmp_path, capsys, key):
    root, weights = dataset
    missing = tmp_path / "missing.safetensors"
    assert main([*argv(root, weights, tmp_path / "out"), "--set", f"{key}={missing}"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"fit-kitti: error: {missing}: no such weights file"
    assert not (tmp_path / "out" / "data").exists()


def _coco(root, image_id=lambda frame: int(frame), category=3) -> list:
    """The dataset's npz detections as COCO results, ``image_id`` written by the given rule."""
    from data_tools.synth_kitti_cli import coco_results

    entries = []
    for path in sorted((root / "training" / "detections").glob("*.npz")):
        with np.load(path) as data:
            for entry in coco_results(path.stem, data["masks"], data["boxes"], data["scores"]):
                entries.append({**entry, "image_id": image_id(path.stem), "category_id": category})
    return entries


def _with_detections(args, path):
    args = list(args)
    args[args.index("--detections") + 1] = str(path)
    return args


@pytest.mark.slow
def test_every_image_id_form_finds_the_same_frames(dataset, tmp_path):
    root, weights = dataset
    assert main(argv(root, weights, tmp_path / "npz", "--max-frames", "2")) == 0
    expected = outputs(tmp_path / "npz")
    numbered = _coco(root, lambda f: 100 + int(f))
    forms = {
        "int": (_coco(root), []),
        "digits": (_coco(root, lambda f: f), []),
        "file name": (_coco(root, lambda f: f"{f}.png"), []),
        "images table inside": (
            {
                "images": [
                    {"id": 100 + int(f), "file_name": f"image_2/{f}.png"}
                    for f in ("000000", "000001", "000002", "000003")
                ],
                "annotations": numbered,
            },
            [],
        ),
        "truck via --categories": (_coco(root, category=8), ["--categories", "truck"]),
    }
    (tmp_path / "images.json").write_text(
        json.dumps({"images": [{"id": 100 + k, "file_name": f"{k:06d}.png"} for k in range(4)]})
    )
    forms["--images table"] = (numbered, ["--images", str(tmp_path / "images.json")])
    for name, (document, extra) in forms.items():
        path = tmp_path / f"{name}.json"
        path.write_text(json.dumps(document))
        out = tmp_path / name.replace(" ", "_")
        assert main(_with_detections(argv(root, weights, out, "--max-frames", "2", *extra), path)) == 0, name
        assert outputs(out) == expected, name


def test_integer_millimetres_with_depth_scale_read_as_metres(dataset, tmp_path):
    import shutil

    from fit.evidence.inputs import DepthSource, read_depth

    root, _ = dataset
    shutil.copytree(root / "training" / "depth", tmp_path / "depth")
    metres = np.load(tmp_path / "depth" / "000000.npy")
    np.save(tmp_path / "depth" / "000000.npy", np.round(metres * 1000).astype(np.uint16))
    read = read_depth(DepthSource(tmp_path / "depth", scale=0.001), "000000")
    assert np.abs(read - metres).max() <= 0.0005 + 1e-6


@pytest.mark.slow
def test_reruns_count_overwrite_and_forget_fixed_failures(dataset, tmp_path, capsys):
    import shutil

    root, weights = dataset
    bad = tmp_path / "kitti"
    shutil.copytree(root / "training", bad)
    image = (bad / "image_2" / "000002.png").read_bytes()
    (bad / "image_2" / "000002.png").write_bytes(b"not a png")
    args = argv(root, weights, tmp_path / "out", "--shard", "0/2")
    args[args.index("--kitti-root") + 1] = str(bad)
    assert main(args + ["--max-frames", "1"]) == 0
    assert (
        "4 frames in the split, 2 in this shard: 0 already done, 1 to fit now, 1 left for a later run"
        in capsys.readouterr().out
    )
    assert main(args) == 1  # frame 000002 fails
    out = tmp_path / "out"
    assert [json.loads(line)["frame"] for line in (out / "errors.jsonl").read_text().splitlines()] == ["000002"]
    other = list(args)
    other[other.index("--shard") + 1] = "1/2"
    assert main(other) == 1  # its own frames fit; the summary still counts shard 0's failure
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == 3 and summary["failures"] == 1 and summary["to_fit"] == 0
    (bad / "image_2" / "000002.png").write_bytes(image)
    os.utime(
        bad / "image_2" / "000002.png", ns=(os.stat(root / "training" / "image_2" / "000002.png").st_mtime_ns,) * 2
    )
    capsys.readouterr()
    assert main(args) == 2  # the image changed since the manifest was written
    assert "--kitti-root" in capsys.readouterr().err
    assert main(args + ["--overwrite"]) == 0 and main(other) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == 4 and summary["failures"] == 0
    assert (out / "errors.jsonl").read_text() == "" and not list((out / "errors").iterdir())


@pytest.mark.slow
def test_viz_draws_what_is_missing(dataset, tmp_path):
    root, weights = dataset
    out = tmp_path / "out"
    assert main(argv(root, weights, out, "--max-frames", "2")) == 0
    assert main(argv(root, weights, out, "--viz", "--max-frames", "1")) == 0
    drawn = sorted(p.name for p in (out / "viz").glob("*.png") if not p.name.endswith("_bev.png"))
    assert drawn == ["000000.png", "000001.png", "000002.png"]  # two fitted before, one now
    (out / "viz" / "000001_bev.png").unlink()
    assert main(argv(root, weights, out, "--viz")) == 0
    assert (out / "viz" / "000001_bev.png").is_file() and (out / "viz" / "000003.glb").is_file()


def test_glb_holds_every_car_posed_in_metres(dataset, tmp_path):
    import trimesh

    root, weights = dataset
    out = tmp_path / "out"
    assert main(argv(root, weights, out, "--viz", "--max-frames", "2")) == 0
    record = json.loads((out / "frames" / "000001.json").read_text())
    scene = trimesh.load(out / "viz" / "000001.glb")
    assert sorted(scene.geometry) == [f"000001_car{k}" for k in range(len(record["cars"]))]
    for k, car in enumerate(record["cars"]):
        low, high = scene.geometry[f"000001_car{k}"].bounds
        x, y, z = car["location"]  # the bottom centre, camera frame (y down); glTF is y up, z backwards
        assert np.allclose([(low[0] + high[0]) / 2, low[1], (low[2] + high[2]) / 2], [x, -y, -z], atol=0.05)
        assert abs((high[1] - low[1]) - car["dimensions"][0]) < 0.05


def test_export_mesh_names_textures_after_the_file(dataset, tmp_path, capsys):
    from fit.commands.export_mesh import main as export_mesh

    root, weights = dataset
    out = tmp_path / "out"
    assert main(argv(root, weights, out, "--max-frames", "2")) == 0
    record = out / "frames" / "000001.json"
    assert export_mesh([str(record), "--out", str(tmp_path / "e" / "a.obj"), "--weights", str(weights)]) == 0
    assert (
        export_mesh([str(record), "--car", "0", "--out", str(tmp_path / "e" / "b.obj"), "--weights", str(weights)]) == 0
    )
    names = sorted(p.name for p in (tmp_path / "e").glob("*.png"))
    cars = len(json.loads(record.read_text())["cars"])
    assert names == sorted([f"a_car{k}.png" for k in range(cars)] + ["b_car0.png"])
    latents = tmp_path / "latents.json"
    latents.write_text(json.dumps({"shape": [1.0] + [0.0] * 7, "texture": [0.0] * 8}))
    assert (
        export_mesh([str(latents), "--out", str(tmp_path / "e" / "c.glb"), "--weights", str(weights), "--scale", "4"])
        == 0
    )
    assert "1 car written to" in capsys.readouterr().out


def test_frame_record_lists_dropped_detections_with_reasons(dataset, tmp_path):
    import shutil

    root, weights = dataset
    shutil.copytree(root / "training", tmp_path / "kitti")
    path = tmp_path / "kitti" / "detections" / "000000.npz"
    with np.load(path) as data:
        masks, boxes, scores = data["masks"], data["boxes"].copy(), data["scores"]
    boxes[0] = [0.0, 20.0, 14.0, 90.0]  # cut by the left edge, 0.2 of its height across the cut
    np.savez(path, masks=masks, boxes=boxes, scores=scores)
    args = argv(root, weights, tmp_path / "out", "--max-frames", "1", "--set", "min_cut_extent=0.3")
    for flag, value in (("--kitti-root", tmp_path / "kitti"), ("--detections", tmp_path / "kitti" / "detections")):
        args[args.index(flag) + 1] = str(value)
    assert main(args) == 0
    record = json.loads((tmp_path / "out" / "frames" / "000000.json").read_text())
    assert record["road"]["map"].startswith("estimate") and record["road"]["depth_calibration"] == "road+contact"
    reason = "cut by the image edge with 0.20 of its box across the cut, under min_cut_extent 0.3"
    assert record["dropped"] == [{"detection": 0, "reason": reason + " (too little of the car in view)"}]
