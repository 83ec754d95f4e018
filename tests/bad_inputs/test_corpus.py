"""Bad inputs across every command: each gets exactly one line on stderr, exit status 2, and
leaves no partial output behind. Each case builds its scenario in a fresh folder and names the
paths that must not exist afterwards."""

from __future__ import annotations

import json
import pickle
import re
from pathlib import Path

import pytest

from data_tools.lidar_depth_cli import main as lidar_depth
from data_tools.make_cars_cli import main as make_cars
from data_tools.render_views_cli import main as render_views
from data_tools.synth_kitti_cli import main as synth_kitti
from fit.commands.eval_kitti import main as eval_kitti
from fit.commands.export_mesh import main as export_mesh
from fit.commands.fit_kitti import main as fit_kitti
from prior.train_cli import main as train_prior

LABEL = "Car 0.00 0 1.50 100.00 100.00 200.00 180.00 1.50 1.60 3.90 1.00 1.50 20.00 1.55\n"


def labels_dir(root: Path, name: str = "gt", text: str = LABEL) -> Path:
    folder = root / name
    folder.mkdir()
    (folder / "000000.txt").write_text(text)
    return folder


def fit_inputs(root: Path) -> dict:
    """A minimal KITTI layout for fit-kitti argument checks (no frame is fitted in these cases)."""
    for sub in ("image_2", "calib", "depth", "detections"):
        (root / "kitti" / sub).mkdir(parents=True)
    (root / "val.txt").write_text("000000\n")
    return {
        "--kitti-root": root / "kitti",
        "--split": root / "val.txt",
        "--detections": root / "kitti" / "detections",
        "--depth": root / "kitti" / "depth",
        "--out": root / "fit_out",
    }


def fit_argv(paths: dict, **changes) -> list[str]:
    values = {**paths, **changes}
    return [str(v) for pair in values.items() for v in pair]


def yaml_file(root: Path, text: str, name: str = "c.yaml") -> Path:
    path = root / name
    path.write_text(text)
    return path


def weights_pair(root: Path, payload: bytes) -> Path:
    path = root / "w.safetensors"
    path.write_bytes(payload)
    return path


def broken_models(root: Path) -> Path:
    """A ShapeNet-layout folder whose only car has no faces."""
    folder = root / "models" / "02958343" / "broken" / "models"
    folder.mkdir(parents=True)
    (folder / "model_normalized.obj").write_text("garbage\n")
    return root / "models"


def truncated_views(root: Path) -> Path:
    from tests.prior.fake_views import write_fake_views

    folder = write_fake_views(root / "views", models=3)
    victim = sorted(folder.glob("*.npz"))[0]
    victim.write_bytes(victim.read_bytes()[:200])
    return folder


def cars_folder_without_cars(root: Path) -> Path:
    (root / "cars" / "02958343").mkdir(parents=True)
    return root / "cars"


def velodyne_without_scans(root: Path) -> Path:
    (root / "kitti" / "velodyne").mkdir(parents=True)
    return root / "kitti"


def real_weights(root: Path) -> Path:
    from prior.decoder import Decoder, DecoderConfig
    from prior.weights import save_decoder

    return save_decoder(
        Decoder(DecoderConfig(grid_size=3, texture_size=8, texture_widths=(2, 2), shape_widths=(4,))),
        root / "w.safetensors",
    )


CASES = {
    # eval-kitti
    "eval: missing split": lambda r: (
        eval_kitti,
        ["--gt", str(labels_dir(r)), "--pred", str(labels_dir(r, "pred")), "--split", str(r / "none.txt")],
        f"--split {r / 'none.txt'}: no such file",
        [],
    ),
    "eval: gt not a folder": lambda r: (
        eval_kitti,
        ["--gt", str(r / "gt"), "--pred", str(r)],
        f"--gt {r / 'gt'}: no such folder",
        [],
    ),
    "eval: json under a file": lambda r: (
        eval_kitti,
        [
            "--gt",
            str(labels_dir(r)),
            "--pred",
            str(labels_dir(r, "pred")),
            "--json",
            str(yaml_file(r, "x", "file") / "r.json"),
        ],
        "exists and is not a folder",
        [r / "file" / "r.json"],
    ),
    "eval: plot into a file": lambda r: (
        eval_kitti,
        ["--gt", str(labels_dir(r)), "--pred", str(labels_dir(r, "pred")), "--plot", str(yaml_file(r, "x", "file"))],
        "exists and is not a folder",
        [],
    ),
    "eval: split id with a path in it": lambda r: (
        eval_kitti,
        [
            "--gt",
            str(labels_dir(r)),
            "--pred",
            str(labels_dir(r, "pred")),
            "--split",
            str(yaml_file(r, "../000000\n", "s.txt")),
        ],
        "a frame id is letters, digits, '_', '-' or '.', got '../000000'",
        [],
    ),
    "eval: malformed label": lambda r: (
        eval_kitti,
        ["--gt", str(labels_dir(r, text="Car 0 0 x\n")), "--pred", str(labels_dir(r, "pred"))],
        "000000.txt:1:",
        [],
    ),
    "eval: split frame without labels": lambda r: (
        eval_kitti,
        [
            "--gt",
            str(labels_dir(r)),
            "--pred",
            str(labels_dir(r, "pred")),
            "--split",
            str(yaml_file(r, "000001\n", "s.txt")),
        ],
        "no label file for 1 frames of the split",
        [],
    ),
    "eval: predictions named 0.txt": lambda r: (
        eval_kitti,
        ["--gt", str(labels_dir(r)), "--pred", str(yaml_file((r / "p").mkdir() or r / "p", LABEL, "0.txt").parent)],
        "no prediction file matches a frame to evaluate (it holds 0.txt; expected names like 000000.txt)",
        [],
    ),
    "eval: empty prediction folder": lambda r: (
        eval_kitti,
        ["--gt", str(labels_dir(r)), "--pred", str((r / "p").mkdir() or r / "p"), "--json", str(r / "j" / "r.json")],
        "no prediction file matches a frame to evaluate (it holds no .txt files",
        [r / "j" / "r.json"],
    ),
    "eval: predictions without scores": lambda r: (
        eval_kitti,
        ["--gt", str(labels_dir(r)), "--pred", str(labels_dir(r, "pred"))],
        "predictions need a 16th (score) column",
        [],
    ),
    # synth-kitti
    "synth: cars folder without cars": lambda r: (
        synth_kitti,
        ["--out", str(r / "s"), "--cars", str(cars_folder_without_cars(r))],
        "no usable car models",
        [r / "s"],
    ),
    "synth: cars folder without cars, out exists": lambda r: (
        synth_kitti,
        ["--out", str((r / "s").mkdir() or r / "s"), "--cars", str(cars_folder_without_cars(r))],
        "no usable car models",
        [r / "s" / ".synth-kitti", r / "s" / "training"],
    ),
    "synth: missing config": lambda r: (
        synth_kitti,
        ["--out", str(r / "s"), "--config", str(r / "none.yaml")],
        "--config",
        [r / "s"],
    ),
    "synth: malformed yaml": lambda r: (
        synth_kitti,
        ["--out", str(r / "s"), "--config", str(yaml_file(r, "scene: [1,\n"))],
        "not valid YAML at line",
        [r / "s"],
    ),
    "synth: wrong type": lambda r: (
        synth_kitti,
        ["--out", str(r / "s"), "--config", str(yaml_file(r, "scene:\n  cars_per_frame: lots\n"))],
        "scene.cars_per_frame must be a number, got 'lots'",
        [r / "s"],
    ),
    "synth: impossible range": lambda r: (
        synth_kitti,
        ["--out", str(r / "s"), "--config", str(yaml_file(r, "scene:\n  min_distance: 80\n"))],
        "scene.min_distance (80) must be below scene.max_distance (60.0)",
        [r / "s"],
    ),
    "synth: unknown key": lambda r: (
        synth_kitti,
        ["--out", str(r / "s"), "--config", str(yaml_file(r, "scene:\n  flying_cars: 2\n"))],
        "scene: unknown key 'flying_cars'",
        [r / "s"],
    ),
    "synth: noise out of range": lambda r: (
        synth_kitti,
        ["--out", str(r / "s"), "--config", str(yaml_file(r, "noise:\n  detector:\n    miss_occluded: 2\n"))],
        "detector.miss_occluded must be in [0, 1], got 2",
        [r / "s"],
    ),
    "synth: out is a file": lambda r: (
        synth_kitti,
        ["--out", str(yaml_file(r, "x", "file"))],
        "exists and is not a folder",
        [],
    ),
    "synth: foreign non-empty out": lambda r: (
        synth_kitti,
        ["--out", str(yaml_file(r, "x", "notes.txt").parent)],
        "folder is not empty and was not written by synth-kitti",
        [r / "training"],
    ),
    "synth: frames 0": lambda r: (
        synth_kitti,
        ["--out", str(r / "s"), "--frames", "0"],
        "--frames must be >= 1, got 0",
        [r / "s"],
    ),
    # make-cars
    "cars: count 0": lambda r: (
        make_cars,
        ["--out", str(r / "c"), "--count", "0"],
        "--count must be >= 1, got 0",
        [r / "c"],
    ),
    "cars: out is a file": lambda r: (
        make_cars,
        ["--out", str(yaml_file(r, "x", "file")), "--count", "1"],
        "exists and is not a folder",
        [],
    ),
    "cars: unknown option": lambda r: (
        make_cars,
        ["--out", str(r / "c"), "--colour", "red"],
        "unrecognized arguments: --colour red",
        [r / "c"],
    ),
    # render-views
    "views: models missing": lambda r: (
        render_views,
        ["--models", str(r / "none"), "--out", str(r / "v")],
        "not a folder",
        [r / "v"],
    ),
    "views: views 0": lambda r: (
        render_views,
        ["--models", str(r), "--out", str(r / "v"), "--views", "0"],
        "--views must be >= 1, got 0",
        [r / "v"],
    ),
    "views: no models": lambda r: (
        render_views,
        ["--models", str(r), "--out", str(r / "v")],
        "no model folders found",
        [r / "v"],
    ),
    "views: every model broken": lambda r: (
        render_views,
        ["--models", str(broken_models(r)), "--out", str(r / "v"), "--workers", "1"],
        "none of the 1 models rendered; the first: broken: model_normalized.obj has no faces",
        [r / "v"],
    ),
    # train-prior
    "train: empty data folder": lambda r: (
        train_prior,
        ["--data", str((r / "d").mkdir() or r / "d"), "--out", str(r / "o")],
        "no index.json",
        [r / "o"],
    ),
    "train: resume without a checkpoint": lambda r: (
        train_prior,
        ["--data", str(truncated_views(r)), "--out", str(r / "o"), "--resume"],
        f"--resume: {r / 'o' / 'checkpoint.pt'} does not exist",
        [r / "o"],
    ),
    "train: truncated views file": lambda r: (
        train_prior,
        ["--data", str(truncated_views(r)), "--out", str(r / "o")],
        "not a readable render-views file (BadZipFile",
        [r / "o"],
    ),
    "train: wrong format version": lambda r: (
        train_prior,
        [
            "--data",
            str(yaml_file((r / "d").mkdir() or r / "d", json.dumps({"format_version": 9}), "index.json").parent),
            "--out",
            str(r / "o"),
        ],
        "render-views format version 9, expected 1",
        [r / "o" / "checkpoint.pt"],
    ),
    "train: unknown config key": lambda r: (
        train_prior,
        ["--data", str(r), "--out", str(r / "o"), "--config", str(yaml_file(r, "image_sise: 3\n"))],
        "unknown key 'image_sise'",
        [r / "o" / "checkpoint.pt"],
    ),
    "train: max steps 0": lambda r: (
        train_prior,
        ["--data", str(r), "--out", str(r / "o"), "--max-steps", "0"],
        "--max-steps must be >= 1, got 0",
        [r / "o"],
    ),
    # fit-kitti
    "fit: missing split": lambda r: (
        fit_kitti,
        fit_argv(fit_inputs(r), **{"--split": r / "none.txt"}),
        "no such file",
        [r / "fit_out"],
    ),
    "fit: pickle weights": lambda r: (
        fit_kitti,
        fit_argv(fit_inputs(r), **{"--weights": weights_pair(r, pickle.dumps({"a": 1}))}),
        "is a pickle / torch.save file, not safetensors",
        [r / "fit_out"],
    ),
    "fit: truncated weights": lambda r: (
        fit_kitti,
        fit_argv(
            fit_inputs(r), **{"--weights": (lambda p: (p.write_bytes(p.read_bytes()[:100]), p)[1])(real_weights(r))}
        ),
        "not a readable safetensors file",
        [r / "fit_out"],
    ),
    "fit: bad shard": lambda r: (
        fit_kitti,
        fit_argv(fit_inputs(r), **{"--shard": "3/2"}),
        "--shard I/N needs 0 <= I < N, got '3/2'",
        [r / "fit_out"],
    ),
    "fit: bad device": lambda r: (
        fit_kitti,
        fit_argv(fit_inputs(r), **{"--device": "tpu"}),
        "--device must be cpu or cuda, got 'tpu'",
        [r / "fit_out"],
    ),
    "fit: detections missing": lambda r: (
        fit_kitti,
        fit_argv(fit_inputs(r), **{"--detections": r / "none.json"}),
        "no such file or folder",
        [r / "fit_out"],
    ),
    "fit: bad config value": lambda r: (
        fit_kitti,
        fit_argv(fit_inputs(r), **{"--config": yaml_file(r, "scorer: lpips\n")}),
        "scorer must be one of loss, image, ssim, got 'lpips'",
        [r / "fit_out"],
    ),
    # lidar-depth
    "lidar: no velodyne": lambda r: (
        lidar_depth,
        ["--kitti-root", str(r), "--out", str(r / "d")],
        "no such folder",
        [r / "d"],
    ),
    "lidar: no scans": lambda r: (
        lidar_depth,
        ["--kitti-root", str(velodyne_without_scans(r)), "--out", str(r / "d")],
        "velodyne/ holds no .bin scans",
        [r / "d"],
    ),
    # export-mesh
    "export: not json": lambda r: (
        export_mesh,
        [str(yaml_file(r, "{", "f.json")), "--out", str(r / "e" / "c.glb")],
        "f.json: not valid JSON",
        [r / "e"],
    ),
    "export: wrong suffix": lambda r: (
        export_mesh,
        [str(yaml_file(r, "{}", "f.json")), "--out", str(r / "e" / "c.ply")],
        "--out must end in .glb or .obj",
        [r / "e"],
    ),
    "export: short latent": lambda r: (
        export_mesh,
        [
            str(yaml_file(r, json.dumps({"shape": [1, 2], "texture": [0] * 8}), "f.json")),
            "--out",
            str(r / "e" / "c.glb"),
        ],
        "'shape' must be 8 numbers, got [1, 2]",
        [r / "e"],
    ),
    "export: neither record nor latents": lambda r: (
        export_mesh,
        [str(yaml_file(r, json.dumps({"cats": []}), "f.json")), "--out", str(r / "e" / "c.glb")],
        "expected a fit-kitti frame record (with 'cars') or latents",
        [r / "e"],
    ),
    "export: car out of range": lambda r: (
        export_mesh,
        [str(yaml_file(r, json.dumps({"cars": []}), "f.json")), "--out", str(r / "e" / "c.glb"), "--car", "2"],
        "--car 2: ",
        [r / "e"],
    ),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_bad_input_gets_one_line_and_leaves_nothing(name, tmp_path, capsys):
    command, argv, message, must_not_exist = CASES[name](tmp_path)
    capsys.readouterr()
    assert command(argv) == 2
    # A progress bar that had started is not a message: only tqdm's lines are left out.
    err = [line for line in capsys.readouterr().err.strip().splitlines() if not re.search(r"\d+%\|", line)]
    assert len(err) == 1, err
    assert ": error: " in err[0] and message in err[0], err[0]
    for path in must_not_exist:
        assert not Path(path).exists(), path


def test_the_corpus_is_large_enough():
    assert len(CASES) >= 45
