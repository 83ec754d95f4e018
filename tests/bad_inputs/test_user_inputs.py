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
    return [str(v) for pair in flags.items() for v in pair] + ["--no-progress", "--workers", "1", *extra]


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
        "no detection matches a frame of the split (its detections name frames such as 55; if its image_ids",
    ),
    "empty detection list": (lambda f, t: edit_coco(f, lambda e: []) or [], "coco.json: lists no detections"),
    "only another category": (
        lambda f, t: edit_coco(f, set_all("category_id", 1)) or [],
        "no detection of --categories [3] in the split's frames; the file has categories 1 (4 detections)",
    ),
    "unknown category name": (lambda f, t: ["--categories", "tractor"], "--categories: unknown category 'tractor'"),
    "image_id names no frame": (
        lambda f, t: edit_coco(f, set_all("image_id", "left.png")) or [],
        "its detections name frames such as left; if its image_ids are ids of a COCO images table, pass --images",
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
        "val.txt:3: frame id 0 is listed twice (first at line 1, as 000000)",
    ),
    "depth scale zero": (lambda f, t: ["--depth-scale", "0"], "--depth-scale must be a positive number, got 0.0"),
    "no steps": (lambda f, t: ["--set", "steps=0"], "steps must be >= 1, got 0"),
    "min score above 1": (lambda f, t: ["--min-score", "1.5"], "min_score must be in [0, 1], got 1.5"),
    "config neither a file nor a name": (lambda f, t: ["--config", "kitty"], "nor a shipped config (names: fit, kitti"),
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


def _zero_focal(flags):
    path = flags["--kitti-root"] / "calib" / "000000.txt"
    lines = path.read_text().splitlines()
    values = lines[2].split()  # P2: fx 0 cx tx 0 fy cy ty 0 0 1 tz
    lines[2] = " ".join([values[0], "0.0", *values[2:]])
    path.write_text("\n".join(lines) + "\n")


def _empty_masks_of_frame_0(entries):
    from pycocotools import mask as mask_utils

    for entry in entries:
        if entry["image_id"] == 0:
            height, width = entry["segmentation"]["size"]
            empty = mask_utils.encode(np.asfortranarray(np.zeros((height, width), np.uint8)))
            entry["segmentation"]["counts"] = empty["counts"].decode("ascii")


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
    "calibration with fx = 0": (lambda f, t: _zero_focal(f) or [], "P2's focal lengths must be positive, got fx = 0"),
    "every mask of the frame empty": (
        lambda f, t: edit_coco(f, _empty_masks_of_frame_0) or [],
        "every one of its 2 detections has an empty mask",
    ),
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


def _halved_counts(entry):
    """The entry's RLE with every run length halved: a mask that decodes to half its area, away
    from its box (the mistake of a writer that counts bytes for pixels)."""
    from pycocotools import mask as mask_utils

    height, width = entry["segmentation"]["size"]
    mask = mask_utils.decode({"size": [height, width], "counts": entry["segmentation"]["counts"].encode()})
    flat = mask.flatten(order="F")
    changes = np.flatnonzero(np.diff(np.concatenate([[0], flat, [1 - flat[-1]]])))
    runs = np.diff(np.concatenate([[0], changes]))[: len(changes)]
    halved = np.repeat(np.arange(len(runs)) % 2, np.maximum(runs // 2, 1))[: height * width]
    cut = np.zeros(height * width, np.uint8)
    cut[: len(halved)] = halved
    rle = mask_utils.encode(np.asfortranarray(cut.reshape((height, width), order="F")))
    entry["segmentation"]["counts"] = rle["counts"].decode("ascii")


def test_implausible_masks_are_dropped_with_their_reason(world, tmp_path):
    flags = scenario(world, tmp_path)

    def change(entries):
        first, second = [e for e in entries if e["image_id"] == 0][:2]
        _halved_counts(first)
        second["bbox"][0] += 200.0 if second["bbox"][0] < 200 else -200.0  # the box moved, not its mask

    edit_coco(flags, change)
    assert fit_kitti(argv(flags)) == 0
    record = json.loads((tmp_path / "out" / "frames" / "000000.json").read_text())
    reasons = sorted(d["reason"] for d in record["dropped"])
    assert len(reasons) == 2 and all("mask" in r for r in reasons), reasons
    assert any("lies outside its box" in r for r in reasons) and record["cars"] == []
    assert (tmp_path / "out" / "data" / "000000.txt").read_text() == ""
    assert len(json.loads((tmp_path / "out" / "frames" / "000001.json").read_text())["cars"]) == 2


def test_exact_duplicate_detections_are_merged_and_counted(world, tmp_path):
    flags = scenario(world, tmp_path)
    edit_coco(flags, lambda entries: entries + [dict(e) for e in entries])
    assert fit_kitti(argv(flags)) == 0
    record = json.loads((tmp_path / "out" / "frames" / "000000.json").read_text())
    assert record["merged_duplicates"] == 2 and len(record["cars"]) == 2
    assert len((tmp_path / "out" / "data" / "000000.txt").read_text().splitlines()) == 2
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["merged_duplicates"] == 4


def test_millimetres_in_a_depth_png_stop_the_run_with_the_fix(world, tmp_path, capsys):
    import cv2

    flags = scenario(world, tmp_path)
    for path in sorted(flags["--depth"].glob("*.npy")):  # 16-bit PNGs holding millimetres, not metres x 256
        cv2.imwrite(str(path.with_suffix(".png")), np.round(np.load(path) * 1000).astype(np.uint16))
        path.unlink()
    capsys.readouterr()
    assert fit_kitti(argv(flags)) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "its unit is not metres; pass --depth-scale 0.001" in err[0], err
    assert not list((tmp_path / "out" / "data").glob("*.txt"))
    assert fit_kitti(argv(flags, "--depth-scale", "0.001", "--overwrite")) == 0  # the fix it names works


def test_a_cut_short_frame_record_is_named_and_refitted(world, tmp_path, capsys):
    from fit.commands.fit_report import main as fit_report

    flags = scenario(world, tmp_path)
    assert fit_kitti(argv(flags)) == 0
    record = tmp_path / "out" / "frames" / "000001.json"
    whole = json.loads(record.read_text())
    record.write_text(record.read_text()[:200])  # a disk that filled, a copy cut off
    capsys.readouterr()
    assert fit_report([str(tmp_path / "out")]) == 0
    err = capsys.readouterr().err
    assert "000001.json is cut short or not a frame record" in err and "Traceback" not in err
    assert fit_kitti(argv(flags)) == 0
    out = capsys.readouterr().out
    assert "000001.json is cut short or not a frame record: refitting 000001" in out and "1 to fit now" in out
    assert json.loads(record.read_text())["cars"] == whole["cars"]


def test_shipped_configs_by_name_from_any_folder(world, tmp_path, monkeypatch):
    flags = scenario(world, tmp_path)
    del flags["--config"]
    monkeypatch.chdir(tmp_path)  # not the checkout: the name must not depend on the working folder
    assert fit_kitti(argv(flags, "--config", "kitti", "--set", "steps=2")) == 0
    config = json.loads((tmp_path / "out" / "manifest.json").read_text())["config"]
    assert config["road_plane"] == "fitted" and config["steps"] == 2


def test_jpeg_images_and_ids_of_any_length(world, tmp_path):
    import cv2

    flags = scenario(world, tmp_path)
    root = flags["--kitti-root"]
    for k, frame_id in enumerate(FRAMES):
        long_id = f"{k:010d}"  # KITTI raw's ten digits; the COCO image_id stays the number
        image = cv2.imread(str(root / "image_2" / f"{frame_id}.png"))
        cv2.imwrite(str(root / "image_2" / f"{long_id}.jpg"), image, [cv2.IMWRITE_JPEG_QUALITY, 98])
        (root / "image_2" / f"{frame_id}.png").unlink()
        (root / "calib" / f"{frame_id}.txt").rename(root / "calib" / f"{long_id}.txt")
        (root / "depth" / f"{frame_id}.npy").rename(root / "depth" / f"{long_id}.npy")
    flags["--split"].write_text("0000000000\n0000000001\n")
    assert fit_kitti(argv(flags)) == 0
    written = sorted(p.name for p in (tmp_path / "out" / "data").glob("*.txt"))
    assert written == ["0000000000.txt", "0000000001.txt"]
    assert all(len(p.read_text().splitlines()) == 2 for p in (tmp_path / "out" / "data").glob("*.txt"))


def test_min_score_drops_low_scored_detections_with_the_reason(world, tmp_path):
    flags = scenario(world, tmp_path)
    edit_coco(flags, first_of_frame_0("score", 0.21))  # a detector's unsure guess
    assert fit_kitti(argv(flags, "--min-score", "0.5")) == 0
    record = json.loads((tmp_path / "out" / "frames" / "000000.json").read_text())
    assert [d["reason"] for d in record["dropped"]] == ["score 0.21 under min_score 0.5"]
    assert len(record["cars"]) == 1
    assert json.loads((tmp_path / "out" / "manifest.json").read_text())["config"]["min_score"] == 0.5
