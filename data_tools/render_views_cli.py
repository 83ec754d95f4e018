"""``render-views``: offscreen views of car models for training the prior.

On-disk format (``FORMAT_VERSION`` 1), one file per model, ``OUT/<model_id>.npz``:

- ``rgb`` (N, S, S, 3) uint8; ``alpha`` (N, S, S) uint8, 255 on the car;
- ``depth`` (N, S, S) float32, camera z in metres, 0 where empty;
- ``K`` (N, 3, 3) float32 intrinsics (pixel centres at integers);
- ``world_to_camera`` (N, 4, 4) float32, canonical object frame (x forward, y down, z left,
  unit box scaled by ``scale``) to camera frame (x right, y down, z forward);
- ``azimuth``, ``elevation`` (N,) degrees, ``distance`` (N,) metres; ``scale`` metres per
  canonical unit.

Files are written atomically, so a model whose file exists is finished and is skipped on a
rerun; ``OUT/index.json`` lists the models and the skipped ones with the reason.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import sys
from pathlib import Path

from .command_line import CommandParser, CommandError, atomic_write, check_output_folder, command

import numpy as np
from tqdm import tqdm

FORMAT_VERSION = 1


def _work(task: tuple) -> tuple[str, str | None]:
    folder, out, views, settings_dict, seed = task
    from .shapenet import ModelError, load_model
    from .views import ViewSettings, render_views

    model_id = Path(folder).name
    try:
        model = load_model(folder)
        settings = ViewSettings(**settings_dict)
        rng = np.random.default_rng([seed, int.from_bytes(model_id.encode()[-8:].rjust(8, b"\0"), "little")])
        arrays = render_views(model, settings, views, rng)
    except ModelError as error:
        return model_id, str(error)
    except Exception as error:  # a model that breaks the renderer must not stop the batch
        return model_id, f"{model_id}: rendering failed: {type(error).__name__}: {error}"
    target = Path(out) / f"{model_id}.npz"
    atomic_write(target, lambda handle: np.savez_compressed(handle, **arrays))
    return model_id, None


@command("render-views")
def main(argv: list[str] | None = None) -> int:
    parser = CommandParser(
        prog="render-views", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--models",
        required=True,
        type=Path,
        help="ShapeNet root (v1 or v2 layout), a synset folder, or a folder of Gazebo models",
    )
    parser.add_argument("--out", required=True, type=Path, help="output folder")
    parser.add_argument("--views", type=int, default=24, help="views per model (default 24)")
    parser.add_argument("--size", type=int, default=128, help="image size in pixels (default 128)")
    parser.add_argument(
        "--azimuth", type=float, nargs=2, default=(0.0, 360.0), metavar=("LOW", "HIGH"), help="degrees (default 0 360)"
    )
    parser.add_argument(
        "--elevation", type=float, nargs=2, default=(0.0, 30.0), metavar=("LOW", "HIGH"), help="degrees (default 0 30)"
    )
    parser.add_argument(
        "--distance",
        type=float,
        nargs=2,
        default=(6.0, 9.0),
        metavar=("LOW", "HIGH"),
        help="metres for a 3.88 m car, scaled with its length (default 6 9)",
    )
    parser.add_argument("--synset", default="02958343", help="ShapeNet synset to read (default: cars)")
    parser.add_argument("--ids", type=Path, help="text file of model ids to render (default: all)")
    parser.add_argument("--workers", type=int, default=min(4, os.cpu_count() or 1), help="processes (default: up to 4)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    args = parser.parse_args(argv)
    from .shapenet import list_models
    from .views import ViewSettings

    if args.views < 1:
        parser.error(f"--views must be >= 1, got {args.views}")
    try:
        settings = ViewSettings(
            size=args.size, azimuth=tuple(args.azimuth), elevation=tuple(args.elevation), distance=tuple(args.distance)
        )
    except ValueError as error:
        parser.error(str(error))
    if not args.models.is_dir():
        parser.error(f"--models {args.models}: not a folder")
    ids = [line.strip() for line in args.ids.read_text().splitlines() if line.strip()] if args.ids else None
    folders = list_models(args.models, args.synset, ids)
    if not folders:
        parser.error(f"--models {args.models}: no model folders found")
    check_output_folder(args.out, "--out")
    created = not args.out.exists()
    args.out.mkdir(parents=True, exist_ok=True)
    todo = [f for f in folders if not (args.out / f"{f.name}.npz").is_file()]
    print(f"{len(folders)} models, {len(folders) - len(todo)} already done, {len(todo)} to render")
    settings_dict = {k: getattr(settings, k) for k in settings.__dataclass_fields__}
    tasks = [(str(f), str(args.out), args.views, settings_dict, args.seed) for f in todo]
    skipped = []
    if args.workers > 1 and len(tasks) > 1:
        with multiprocessing.get_context("spawn").Pool(args.workers) as pool:
            results = list(tqdm(pool.imap_unordered(_work, tasks), total=len(tasks), desc="render-views", unit="model"))
    else:
        results = [_work(t) for t in tqdm(tasks, desc="render-views", unit="model")]
    skipped = sorted((model_id, reason) for model_id, reason in results if reason)
    if results and len(skipped) == len(results) and not any(args.out.glob("*.npz")):
        if created:
            args.out.rmdir()
        raise CommandError(
            f"--models {args.models}: none of the {len(results)} models rendered; the first: {skipped[0][1]}"
        )
    index_path = args.out / "index.json"
    previous = json.loads(index_path.read_text()) if index_path.is_file() else {}
    done = sorted(p.stem for p in args.out.glob("*.npz") if not p.name.startswith("."))
    index = {
        "format_version": FORMAT_VERSION,
        "views": args.views,
        "settings": settings_dict,
        "models": done,
        "skipped": {**previous.get("skipped", {}), **dict(skipped)},
    }
    for model_id in done:
        index["skipped"].pop(model_id, None)
    index_path.write_text(json.dumps(index, indent=1))
    print(f"{len(done)} models rendered in {args.out}")
    if skipped:
        print(f"skipped {len(skipped)} models:")
        for model_id, reason in skipped:
            print(f"  {reason}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
