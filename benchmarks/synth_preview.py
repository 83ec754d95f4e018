"""Draw synthetic KITTI frames with their 2D labels above their depth estimate, as one PNG.

python benchmarks/synth_preview.py SYNTH_DIR OUT.png [--frames 4]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from data_tools.kitti import read_frame_ids, read_labels  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("synth", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--frames", type=int, default=4)
    args = parser.parse_args()
    rows = []
    for frame_id in read_frame_ids(args.synth / "ImageSets" / "val.txt")[: args.frames]:
        image = cv2.imread(str(args.synth / "training" / "image_2" / f"{frame_id}.png"))
        depth = cv2.imread(str(args.synth / "training" / "depth" / f"{frame_id}.png"), cv2.IMREAD_UNCHANGED) / 256.0
        labels = read_labels(args.synth / "training" / "label_2" / f"{frame_id}.txt")
        for kind, box, occ in zip(labels.type, labels.bbox, labels.occluded):
            colour = {"Car": (0, 220, 0), "Van": (255, 160, 0)}.get(kind, (0, 0, 255))
            cv2.rectangle(image, (int(box[0]), int(box[1])), (int(box[2]), int(box[3])), colour, 1)
            if kind != "DontCare":
                cv2.putText(
                    image, f"{kind} occ{occ}", (int(box[0]), int(box[1]) - 2), cv2.FONT_HERSHEY_SIMPLEX, 0.35, colour, 1
                )
        shown = cv2.applyColorMap((np.clip(depth / 60.0, 0, 1) * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
        shown[depth <= 0] = 0
        rows += [image, shown]
    cv2.imwrite(str(args.out), np.concatenate(rows, 0))
    print(f"preview: {args.out}")


if __name__ == "__main__":
    main()
