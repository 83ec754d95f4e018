"""``export-mesh``: textured meshes (GLB, or OBJ + MTL + PNG) of fitted cars or of latents.

INPUT is either
  - a fit-kitti frame record, OUT/frames/<id>.json: every fitted car of the frame at its
    fitted size and pose, in metres, in one scene (camera frame turned y-up: x right, y up,
    the camera looking down -z), or only car K with --car K;
  - or a latents JSON, {"shape": [D floats], "texture": [D floats]} (or a list of such
    objects, one picked with --car): the decoded car in its own frame (x forward, y up,
    length about 1), times --scale.
Each mesh is named after the output file (<stem>_car<k>), and so is its OBJ texture
(<stem>_car<k>.png), so exports into one folder never overwrite each other's textures.

Examples:
  export-mesh fits/frames/000012.json --out street_000012.glb
  export-mesh fits/frames/000012.json --car 2 --out car2.obj
  export-mesh latents.json --out car.glb --scale 3.9
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from data_tools.command_line import CommandParser, CommandError, check_output_folder, command, existing_file


def _parser() -> argparse.ArgumentParser:
    parser = CommandParser(
        prog="export-mesh", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("input", type=Path, help="a fit-kitti frames/<id>.json record, or a latents JSON")
    parser.add_argument("--out", type=Path, required=True, help="output file, .glb or .obj")
    parser.add_argument(
        "--car", type=int, help="export only this car (its position in the record's cars, or in a latents list)"
    )
    parser.add_argument("--scale", type=float, default=1.0, help="latents only: metres per canonical unit (default 1)")
    parser.add_argument(
        "--weights",
        type=Path,
        help="decoder weights (default: the bundled prior; a frame record needs the weights it was fitted with)",
    )
    return parser


def _latents(document, path: Path, car: int | None) -> tuple[list, list]:
    items = document if isinstance(document, list) else [document]
    if not items or not all(isinstance(i, dict) and {"shape", "texture"} <= set(i) for i in items):
        raise CommandError(
            f"{path}: expected a fit-kitti frame record (with 'cars') or latents {{'shape': [...], 'texture': [...]}}"
        )
    if car is None and len(items) > 1:
        raise CommandError(f"{path}: holds {len(items)} latent pairs; pick one with --car")
    index = car or 0
    if not 0 <= index < len(items):
        raise CommandError(f"--car {index}: {path} holds {len(items)} latent pairs")
    return items[index]["shape"], items[index]["texture"]


@command("export-mesh")
def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    existing_file(args.input, "input")
    if args.out.suffix.lower() not in (".glb", ".obj"):
        raise CommandError(f"--out must end in .glb or .obj, got {args.out}")
    if not args.scale > 0:
        raise CommandError(f"--scale must be positive, got {args.scale}")
    check_output_folder(args.out.parent, "--out")
    try:
        document = json.loads(args.input.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise CommandError(f"{args.input}: not valid JSON ({error})") from None
    import torch

    from prior.export import export_scene, textured_trimesh
    from prior.weights import WeightsError, load_decoder

    from fit.report.pictures import posed_meshes

    try:
        decoder = load_decoder(args.weights)
    except WeightsError as error:
        raise CommandError(str(error)) from None
    size = decoder.config.latent_size
    stem = args.out.stem
    if isinstance(document, dict) and "cars" in document:
        from dataclasses import replace

        from fit.records import CarFit

        try:
            cars = [CarFit.from_json(car) for car in document["cars"]]
        except (TypeError, ValueError) as error:
            raise CommandError(f"{args.input}: not a fit-kitti frame record ({error})") from None
        if args.car is not None:
            if not 0 <= args.car < len(cars):
                raise CommandError(f"--car {args.car}: {args.input} holds {len(cars)} cars")
            cars = [c if k == args.car else replace(c, finite=False) for k, c in enumerate(cars)]
        try:
            meshes = posed_meshes(cars, decoder, prefix=f"{stem}_car")
        except (KeyError, TypeError, ValueError, RuntimeError) as error:
            raise CommandError(
                f"{args.input}: not a fit-kitti frame record this decoder can read ({type(error).__name__}: {error})"
            ) from None
        if not meshes:
            raise CommandError(
                f"{args.input}: no fitted car to export"
                + (f" (car {args.car} did not fit)" if args.car is not None else "")
            )
    else:
        shape, texture = _latents(document, args.input, args.car)
        for name, values in (("shape", shape), ("texture", texture)):
            if not (
                isinstance(values, list) and len(values) == size and all(isinstance(v, (int, float)) for v in values)
            ):
                raise CommandError(f"{args.input}: '{name}' must be {size} numbers, got {values!r}"[:300])
        with torch.no_grad():
            decoded = decoder(torch.tensor([shape], dtype=torch.float32), torch.tensor([texture], dtype=torch.float32))
        meshes = [
            textured_trimesh(
                decoded.verts[0],
                decoder.faces,
                decoder.face_uvs,
                decoder.face_tiles,
                decoded.textures[0],
                args.scale,
                name=f"{stem}_car{args.car or 0}",
            )
        ]
    path = export_scene(meshes, args.out)
    print(f"{len(meshes)} car{'s' if len(meshes) != 1 else ''} written to {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
