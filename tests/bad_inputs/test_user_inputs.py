"""A user's own inputs to fit-kitti, wrong in each way found in practice.

Run-level mistakes (nothing in the run could be right) get one line on stderr, exit status 2,
and leave OUT as it was: absent when it was absent, its results untouched when it had some.
Per-frame mistakes (one frame's bad box, score or depth map) are recorded with their reason
in errors.jsonl; the frame gets no label file, the other frames are fitted, the exit status is 1.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from data_tools.synth_kitti_cli import coco_results
from fit.commands.fit_kitti import main as fit_kitti
from prior.decoder import Decoder, DecoderConfig
from prior.weights import save_decoder

from tests.fit.synthetic_frame import make_frame, two_cars, write_frame

SMALL = DecoderConfig(grid_size=4, texture_size=8, texture_widths=(4, 4), shape_widths=(8,))
FRAMES = ("000000", "000001")


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    """Two exact frames (npz and COCO detections, float metre depth), a tiny decoder, a 2-step config."""
    root = tmp_path_factory.mktemp("user")
    torch.manual_seed(0)
    decoder = Decoder(SMALL).eval()
    save_decoder(decoder, root / "w.safetensors")
    save_decoder(Decoder(SMALL).eval(), root / "other.safetensors")
    coco = []
    for k, frame_id in enumerate(FRAMES):
        inputs, labels = make_frame(decoder, two_cars(decoder, seed=k), frame_id=frame_id, seed=k)
        write_frame(root / "kitti", inputs, labels)
        coco += coco_results(frame_id, inputs.detections.masks, inputs.detections.boxes, inputs.detections.scores)
    (root / "coco.json").write_text(json.dumps(coco))
    (root / "val.txt").write_text("".join(f"{f}\n" for f in FRAMES))
    (root / "fast.yaml").write_text(yaml.safe_dump({"steps": 2}))
    (root / "slow.yaml").write_text(yaml.safe_dump({"steps": 3}))
    return root


def scenario(world: Path, tmp: Path) -> dict:
    """A private copy of the world's inputs; the returned flags point into it."""
    shutil.copytree(world, tmp / "in")
    root = tmp / "in"
    return {
        "--kitti-root": root / "kitti",
        "--split": root / "val.txt",
        "--detections": root / "coco.json",
        "--depth": root / "kitti" / "depth",
        "--out": tmp / "out",
        "--weights": root / "w.safetensors",
        "--config": root / "fast.yaml",
    }


def argv(flags: dict, *extra: str) -> list[str]:
    return [str(v) for pair in flags.items() for v in pair] + ["--no-progress", *extra]


def edit_coco(flags: dict, change) -> None:
    """Apply ``change(entries)`` to the scenario's COCO detections (in place, or returning new ones)."""
    path = flags["--detections"]
    entries = json.loads(path.read_text())
    result = change(entries)
    path.write_text(json.dumps(entries if result is None else result))


def set_all(key, value):
    return lambda entries: [e.update({key: value}) for e in entries] and None


def first_of_frame_0(key, value):
    def change(entries):
        next(e for e in entries if e["image_id"] == 0)[key] = value

    return change


def put(path: Path, text: str, extra: list | None = None) -> list:
    path.write_text(text)
    return extra or []


def tree(path: Path) -> dict:
    return (
        {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}
        if path.exists()
        else {}
    )


# Each case: (prepare(flags, tmp) -> extra argv, expected message). OUT must be left as it was.
RUN_LEVEL = {
    "no detection matches a frame": (
        lambda f, t: edit_coco(f, set_all("image_id", 55)) or [],
        "no detection matches a frame of the split (its detections name frames such as 000055)",
    ),
    "empty detection list": (lambda f, t: edit_coco(f, lambda e: []) or [], "coco.json: lists no detections"),
    "only another category": (
        lambda f, t: edit_coco(f, set_all("category_id", 1)) or [],
        "no detection of --categories [3] in the split's frames; the file has categories 1 (4 detections)",
    ),
    "unknown category name": (lambda f, t: ["--categories", "tractor"], "--categories: unknown category 'tractor'"),
    "image_id names no frame": (
        lambda f, t: edit_coco(f, set_all("image_id", "left.png")) or [],
        "no image_id names a KITTI frame (e.g. 'left.png'; pass --images",
    ),
    "detections not a list": (lambda f, t: put(f["--detections"], '{"a": 1}'), "needs 'annotations'"),
    "entry without segmentation": (
        lambda f, t: edit_coco(f, lambda e: [{k: v for k, v in x.items() if k != "segmentation"} for x in e]) or [],
        "entry 0 lacks image_id / bbox / score / segmentation",
    ),
    "npz folder without the split's frames": (
        lambda f, t: (f.update({"--detections": t / "empty"}), (t / "empty").mkdir()) and [],
        "no <id>.npz for any frame of the split (e.g. 000000.npz)",
    ),
    "duplicate yaml key": (lambda f, t: put(f["--config"], "steps: 2\nsteps: 3\n"), "duplicate key 'steps' at line 2"),
    "duplicate split id": (
        lambda f, t: put(f["--split"], "000000\n000001\n0\n"),
        "val.txt:3: frame id 000000 is listed twice (first at line 1)",
    ),
    "depth scale zero": (lambda f, t: ["--depth-scale", "0"], "--depth-scale must be a positive number, got 0.0"),
    "images table not a table": (
        lambda f, t: put(t / "images.json", '{"images": 3}', ["--images", str(t / "images.json")]),
        "'images' must be a list of {id, file_name}",
    ),
}


@pytest.mark.parametrize("name", sorted(RUN_LEVEL))
def test_run_level_mistake_is_one_line_and_leaves_no_output(name, world, tmp_path, capsys):
    flags = scenario(world, tmp_path)
    prepare, message = RUN_LEVEL[name]
    extra = prepare(flags, tmp_path)
    capsys.readouterr()
    assert fit_kitti(argv(flags, *extra)) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("fit-kitti: error: ") and message in err[0], err
    assert not (tmp_path / "out").exists()


RERUNS = {
    "another config": (
        lambda f: f.update({"--config": f["--config"].with_name("slow.yaml")}),
        "(--config differs: steps 2 there, 3 now)",
    ),
    "other weights": (
        lambda f: f.update({"--weights": f["--weights"].with_name("other.safetensors")}),
        "(--weights differ: ",
    ),
    "changed detections": (lambda f: edit_coco(f, lambda e: e[:-1]), "--detections"),
    "another depth kind": (lambda f: None, "(--depth-kind differs: 'metric' there, 'inverse-relative' now)"),
}


@pytest.mark.parametrize("name", sorted(RERUNS))
def test_rerun_with_other_inputs_stops_and_keeps_the_results(name, world, tmp_path, capsys):
    flags = scenario(world, tmp_path)
    assert fit_kitti(argv(flags)) == 0
    before = tree(tmp_path / "out")
    change, message = RERUNS[name]
    change(flags)
    extra = ["--depth-kind", "inverse-relative"] if name == "another depth kind" else []
    capsys.readouterr()
    assert fit_kitti(argv(flags, *extra)) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0] and "pass --overwrite" in err[0], err
    assert tree(tmp_path / "out") == before


def test_results_without_a_manifest_are_not_mixed_with_new_ones(world, tmp_path, capsys):
    flags = scenario(world, tmp_path)
    (tmp_path / "out" / "data").mkdir(parents=True)
    (tmp_path / "out" / "data" / "000000.txt").write_text("")
    assert fit_kitti(argv(flags)) == 2
    assert "holds results made from other inputs (no manifest.json to compare with)" in capsys.readouterr().err
    assert (tmp_path / "out" / "data" / "000000.txt").read_text() == ""


def _nan_box(entries):
    next(e for e in entries if e["image_id"] == 0)["bbox"][2] = float("nan")


def _int_millimetres(flags, tmp):
    depth = np.load(flags["--depth"] / "000000.npy")
    np.save(flags["--depth"] / "000000.npy", np.round(depth * 1000).astype(np.uint16))


def _truncated_depth(flags, tmp):
    path = flags["--depth"] / "000000.npy"
    np.savez(path.with_suffix(".npz"), depth=np.load(path))
    path.unlink()
    data = path.with_suffix(".npz").read_bytes()
    path.with_suffix(".npz").write_bytes(data[: len(data) // 2])


# Each case: (prepare(flags, tmp) -> extra argv, the reason recorded for frame 000000).
PER_FRAME = {
    "NaN score": (
        lambda f, t: edit_coco(f, first_of_frame_0("score", float("nan"))) or [],
        "score nan is not a probability in [0, 1]",
    ),
    "score 5": (
        lambda f, t: edit_coco(f, first_of_frame_0("score", 5.0)) or [],
        "score 5.0 is not a probability in [0, 1]",
    ),
    "negative box size": (
        lambda f, t: edit_coco(f, first_of_frame_0("bbox", [100.0, 50.0, -20.0, 30.0])) or [],
        "has no positive width and height",
    ),
    "NaN box": (lambda f, t: edit_coco(f, _nan_box) or [], "is not finite"),
    "box outside the image": (
        lambda f, t: edit_coco(f, first_of_frame_0("bbox", [-40.0, 50.0, 30.0, 30.0])) or [],
        "lies outside the 480 x 160 image",
    ),
    "bbox of 3 numbers": (
        lambda f, t: edit_coco(f, first_of_frame_0("bbox", [1.0, 2.0, 3.0])) or [],
        "bbox must be 4 numbers [x, y, w, h], got [1.0, 2.0, 3.0]",
    ),
    "score not a number": (
        lambda f, t: edit_coco(f, first_of_frame_0("score", "high")) or [],
        "score must be a number, got 'high'",
    ),
    "integer millimetres without a scale": (
        lambda f, t: _int_millimetres(f, t) or [],
        "depth holds integers (uint16), whose unit is unknown; pass --depth-scale",
    ),
    "truncated npz depth": (lambda f, t: _truncated_depth(f, t) or [], "not a readable depth file"),
    "inverse-relative without road": (lambda f, t: ["--depth-kind", "inverse-relative"], "too little road in view"),
}


@pytest.mark.parametrize("name", sorted(PER_FRAME))
def test_per_frame_mistake_is_recorded_never_written_into_labels(name, world, tmp_path, capsys):
    flags = scenario(world, tmp_path)
    prepare, reason = PER_FRAME[name]
    extra = prepare(flags, tmp_path)
    assert fit_kitti(argv(flags, *extra)) == 1
    out = tmp_path / "out"
    errors = [json.loads(line) for line in (out / "errors.jsonl").read_text().splitlines()]
    assert [e["frame"] for e in errors][:1] == ["000000"] and reason in errors[0]["error"], errors
    assert "internal error" not in errors[0]["error"]
    assert not (out / "data" / "000000.txt").exists()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failed_frames"]["000000"] == errors[0]["error"]
    if name != "inverse-relative without road":  # that one refuses every frame of this road-less world
        assert (out / "data" / "000001.txt").is_file()
    for record in (out / "frames").glob("*.json"):
        json.loads(
            record.read_text(), parse_constant=lambda token: pytest.fail(f"{record} holds {token}, which is not JSON")
        )
