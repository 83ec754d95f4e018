"""A ``fit-kitti`` output folder: what is in it, what made it, and how it stays true.

OUT holds

- ``manifest.json``: what the results were made from: the fit config (every key), the
  decoder weights' SHA-256, each input path with its file count, bytes and newest mtime, and
  the input options (categories, depth kind and scale). A rerun into OUT compares its own
  manifest with this one and stops, naming the first difference, unless told to overwrite:
  results of two configurations never mix in one folder.
- ``data/<id>.txt`` and ``frames/<id>.json`` for each fitted frame (a frame is done when both
  exist; the JSON is written first);
- ``errors/<id>.json`` for each frame that failed last time it was tried (removed when it
  later succeeds), and ``errors.jsonl``, every such record of the folder, all shards, one a
  line, rewritten atomically at the end of every run;
- ``summary.json``: every frame under OUT, all shards, also rewritten at the end of every run.

Every file is written atomically (a temporary sibling renamed over it), so a killed run
leaves only whole files.
"""

from __future__ import annotations

import hashlib
import json
import math
import shutil
from collections import Counter
from pathlib import Path

import numpy as np

from data_tools.command_line import atomic_write_text
from fit.records import CarFit, FrameFit

MANIFEST = "manifest.json"
MANIFEST_VERSION = 1
RESULTS = ("data", "frames", "errors", "viz", "errors.jsonl", "summary.json", "report.html", "report_files", MANIFEST)


class ManifestMismatch(ValueError):
    """OUT was written from other inputs; the message names the first difference."""


def finite_json(value):
    """``value`` with every non-finite float replaced by None, so ``json.dumps(allow_nan=False)``
    writes real JSON (NaN is not JSON)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_json(v) for v in value]
    return value


def file_digest(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def input_stamp(path: Path, patterns: tuple[str, ...] = ("*",)) -> dict:
    """``{path, files, bytes, mtime}`` of a file, or of the files matching ``patterns`` in a folder
    (mtime: the newest, in nanoseconds)."""
    path = Path(path).resolve()
    files = [path] if path.is_file() else sorted({p for pattern in patterns for p in path.glob(pattern) if p.is_file()})
    stats = [p.stat() for p in files]
    return {
        "path": str(path),
        "files": len(files),
        "bytes": sum(s.st_size for s in stats),
        "mtime": max((s.st_mtime_ns for s in stats), default=0),
    }


def make_manifest(config: dict, weights: Path, inputs: dict, options: dict) -> dict:
    """The manifest of a run: ``inputs`` maps a flag to its ``input_stamp``."""
    return {
        "version": MANIFEST_VERSION,
        "config": config,
        "weights": {"path": str(Path(weights).resolve()), "sha256": file_digest(weights)},
        "inputs": inputs,
        "options": options,
    }


def manifest_difference(old: dict, new: dict) -> str | None:
    """One line naming the first difference between two manifests, or None when they agree."""
    if old.get("version") != new.get("version"):
        return f"manifest version {old.get('version')!r}, this fit-kitti writes {new.get('version')!r}"
    changed = [
        k for k in sorted(set(old["config"]) | set(new["config"])) if old["config"].get(k) != new["config"].get(k)
    ]
    if changed:
        k = changed[0]
        more = f" and {len(changed) - 1} more keys" if len(changed) > 1 else ""
        return f"--config differs: {k} {old['config'].get(k)!r} there, {new['config'].get(k)!r} now{more}"
    if old["weights"]["sha256"] != new["weights"]["sha256"]:
        return f"--weights differ: {old['weights']['path']} there, {new['weights']['path']} now"
    for flag in sorted(set(old["inputs"]) | set(new["inputs"])):
        before, now = old["inputs"].get(flag), new["inputs"].get(flag)
        if before == now:
            continue
        if before is None or now is None or before["path"] != now["path"]:
            return f"{flag} differs: {(before or {}).get('path')} there, {(now or {}).get('path')} now"
        what = next(k for k in ("files", "bytes", "mtime") if before[k] != now[k])
        return f"{flag} {now['path']} changed since (its {what} differ)"
    for key in sorted(set(old["options"]) | set(new["options"])):
        if old["options"].get(key) != new["options"].get(key):
            return (
                f"--{key.replace('_', '-')} differs: {old['options'].get(key)!r} there, {new['options'].get(key)!r} now"
            )
    return None


def claim(out: Path, manifest: dict, overwrite: bool) -> None:
    """Make ``out`` hold results of ``manifest``: a new folder gets it; a folder with the same
    manifest is resumed; another manifest (or results with none) raises ``ManifestMismatch``
    unless ``overwrite``, which removes the old results (only the files this module writes)."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / MANIFEST
    has_results = (out / "data").exists() or (out / "frames").exists()
    if path.is_file() or has_results:
        difference = f"no {MANIFEST} to compare with"
        if path.is_file():
            try:
                difference = manifest_difference(json.loads(path.read_text()), manifest)
            except (json.JSONDecodeError, KeyError, TypeError, AttributeError):
                difference = f"an unreadable {MANIFEST}"
        if difference is not None and not overwrite:
            raise ManifestMismatch(
                f"--out {out}: holds results made from other inputs ({difference}); pass --overwrite to replace "
                "them, or choose another --out"
            )
        if difference is not None:
            for name in RESULTS:
                target = out / name
                if target.is_dir():
                    shutil.rmtree(target)
                elif target.exists():
                    target.unlink()
    # The manifest before the folders: a shard started at the same moment then finds either
    # nothing (and claims the same) or this manifest, never results without one.
    if not path.is_file():
        atomic_write_text(path, json.dumps(manifest, indent=1))
    for sub in ("data", "frames", "errors"):
        (out / sub).mkdir(exist_ok=True)


def read_record(out: Path, frame_id: str) -> dict | None:
    """The frame's ``frames/<id>.json`` record with its ``"cars"`` read as ``CarFit`` records, or
    None where it is missing or cannot be read back (cut short, not JSON, a car that is not a
    ``CarFit`` record): such a frame is not done."""
    try:
        record = json.loads((Path(out) / "frames" / f"{frame_id}.json").read_text())
        return {**record, "cars": [CarFit.from_json(car) for car in record["cars"]]}
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError, ValueError):
        return None


def frame_done(out: Path, frame_id: str) -> bool:
    """Whether both of the frame's files are there and its record reads back."""
    return (Path(out) / "data" / f"{frame_id}.txt").is_file() and read_record(out, frame_id) is not None


def run_records(out: Path) -> tuple[dict[str, dict], list[str]]:
    """Every done frame's record (``read_record``), by frame id in order, and the frames whose
    ``frames/<id>.json`` exists but does not read back; each record is read once."""
    done, unreadable = {}, []
    for path in sorted((Path(out) / "frames").glob("*.json")):
        record = read_record(out, path.stem)
        if record is None:
            unreadable.append(path.stem)
        elif (Path(out) / "data" / f"{path.stem}.txt").is_file():
            done[path.stem] = record
    return done, unreadable


def write_frame(out: Path, fit, seconds: float, dropped: list | None = None, merged: int = 0) -> None:
    """A fitted frame's JSON record, then its labels (into the ``data/`` and ``frames/`` that
    ``claim`` makes); a failure recorded earlier is removed. ``dropped``: the detections not
    fitted, with their reasons; ``merged``: exact duplicate detections merged away."""
    from data_tools.kitti import write_labels

    record = {
        "frame": fit.frame_id,
        "seconds": seconds,
        "cars": [car.to_json() for car in fit.cars],
        "dropped": dropped or [],
        "merged_duplicates": int(merged),
        "timings": fit.timings,
        "road": fit.road,
    }
    # The JSON goes first: a frame counts as done only once its label file exists too.
    atomic_write_text(
        out / "frames" / f"{fit.frame_id}.json", json.dumps(finite_json(record), indent=1, allow_nan=False)
    )
    write_labels(out / "data" / f"{fit.frame_id}.txt", fit.labels)
    stale = out / "errors" / f"{fit.frame_id}.json"
    if stale.exists():
        stale.unlink()


def read_frame_fit(out: Path, frame_id: str):
    """A done frame's ``fit.records.FrameFit`` rebuilt from its files (labels, records, timings)."""
    from data_tools.kitti import read_labels

    record = read_record(out, frame_id)
    if record is None:
        raise ValueError(f"{Path(out) / 'frames' / f'{frame_id}.json'}: cut short or not a frame record")
    labels = read_labels(out / "data" / f"{frame_id}.txt")
    return FrameFit(frame_id, labels, record["cars"], record.get("timings", {}), record.get("road", {}))


def heading_margins(cars: list[CarFit]) -> np.ndarray:
    """(M,) float64 the ``heading_margin`` of each labelled (finite) car of a frame, in label
    order: inf where no hypothesis turned the car round."""
    margins = [np.inf if car.heading_margin is None else car.heading_margin for car in cars if car.finite]
    return np.array(margins, dtype=np.float64)


def record_error(out: Path, frame_id: str, message: str, details: str | None = None) -> None:
    """Record that ``frame_id`` failed, with a one-line reason (and a traceback for a bug)."""
    record = {"frame": frame_id, "error": message}
    if details:
        record["traceback"] = details
    atomic_write_text(out / "errors" / f"{frame_id}.json", json.dumps(record))


def failures(out: Path) -> dict[str, dict]:
    """``{frame: record}`` for every failure recorded under ``out`` whose frame is not done."""
    found = {}
    for path in sorted((out / "errors").glob("*.json")):
        try:
            record = json.loads(path.read_text())
        except (json.JSONDecodeError, OSError):
            continue
        if not frame_done(out, record.get("frame", path.stem)):
            found[record.get("frame", path.stem)] = record
    return found


def mask_offsets(cars: list[CarFit]) -> dict[str, int]:
    """How many of ``cars`` had their mask moved by each offset onto the image's edges
    (``fit.evidence.mask_edges``; "-2": shrunk by 2 px), offsets in increasing order.

    >>> from dataclasses import replace
    >>> from fit.records import EXAMPLE_CAR
    >>> car = CarFit.from_json(EXAMPLE_CAR)
    >>> mask_offsets([replace(car, mask_offset_px=1), replace(car, mask_offset_px=-2), replace(car, mask_offset_px=1)])
    {'-2': 1, '1': 2}
    """
    counts = Counter(car.mask_offset_px for car in cars)
    return {str(offset): counts[offset] for offset in sorted(counts)}


def mask_offset_line(offsets: dict[str, int], reach: int) -> str | None:
    """One line on how the run's masks were moved (``mask_offsets``), None where none were;
    it warns where a quarter of the cars moved as far as ``reach`` allows, as masks that err
    by more than that would.

    >>> line = mask_offset_line({"-3": 30, "0": 50, "1": 20}, 3)
    >>> line.split("; ")[0]
    'masks moved onto the image edges: 50 % of 100 cars (20 % grown, 30 % shrunk)'
    >>> line.split("; ")[1]
    '30 % by the full 3 px: the masks may err by more (mask_snap_px)'
    >>> mask_offset_line({"0": 5}, 3) is None
    True
    """
    total = sum(offsets.values())
    grown = sum(n for offset, n in offsets.items() if int(offset) > 0)
    shrunk = sum(n for offset, n in offsets.items() if int(offset) < 0)
    if not total or not grown + shrunk:
        return None
    line = (
        f"masks moved onto the image edges: {100 * (grown + shrunk) / total:.0f} % of {total} cars "
        f"({100 * grown / total:.0f} % grown, {100 * shrunk / total:.0f} % shrunk)"
    )
    at_reach = sum(n for offset, n in offsets.items() if abs(int(offset)) >= reach > 0)
    if at_reach >= 0.25 * total:
        line += f"; {100 * at_reach / total:.0f} % by the full {reach} px: the masks may err by more (mask_snap_px)"
    return line


def write_summary(out: Path, split: list[str], run: dict | None = None) -> dict:
    """Rewrite ``errors.jsonl`` and ``summary.json`` from everything under ``out`` (all shards);
    ``run`` (e.g. device, version) is written into the summary as it is."""
    failed = failures(out)
    atomic_write_text(out / "errors.jsonl", "".join(json.dumps(failed[f]) + "\n" for f in sorted(failed)))
    by_frame, _ = run_records(out)
    done, records = list(by_frame), list(by_frame.values())
    cars = [car for r in records for car in r["cars"]]
    seconds = [r["seconds"] for r in records if r.get("seconds") is not None]
    in_split = set(split)
    summary = {
        "frames": len(done),
        "frames_in_split": len(split),
        "frames_not_in_split": len(set(done) - in_split),
        "to_fit": len([f for f in split if f not in set(done) and f not in failed]),
        "cars": len(cars),
        "dropped_detections": sum(len(r.get("dropped", [])) for r in records),
        "merged_duplicates": sum(r.get("merged_duplicates", 0) for r in records),
        "seconds_per_frame": sum(seconds) / len(seconds) if seconds else None,
        "mask_offsets": mask_offsets(cars),
        "failures": len(failed),
        "failed_frames": {f: failed[f]["error"] for f in sorted(failed)},
        **(run or {}),
    }
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1))
    return summary
