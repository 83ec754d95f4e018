"""``OUT/report.html``: one offline page that shows a fit run to a person.

``build_report(out, truth)`` reads everything a ``fit-kitti`` folder holds (``summary.json``,
``manifest.json``, ``errors.jsonl``, ``frames/``, ``data/``, ``viz/``) and writes

- the run: frames, cars, failures with their reasons, seconds a frame, the config, the weights
  digest, the device and the version;
- with ground truth (a ``label_2`` folder): the KITTI table (3D, BEV, 2D box and AOS; AP|R40
  and AP|R11; easy / moderate / hard at IoU 0.7 and 0.5; a warning where a level has too few
  objects for AP|R40), the precision-recall curves, the flip rate and the dimension errors of
  matched cars (``fit.evaluation.box_quality``);
- a row a frame: the overlay and bird's-eye pictures (thumbnails that open full size) and a
  table of its cars; worst frames first when there is ground truth (most missed, spurious and
  flipped cars);
- one table of every car, sortable by any column (click its head) and filtered by a text box.

The page needs no network: its style and script are inline, its pictures are files under OUT
(``viz/`` and ``report_files/``) referenced by relative paths.
"""

from __future__ import annotations

import html
import json
import math
from pathlib import Path

import numpy as np


from data_tools.command_line import atomic_write_text

from fit.objective.losses import TERMS
from fit.records import CarFit
from fit.report.run_folder import heading_margins, run_records

REPORT = "report.html"
FILES = "report_files"
LOSSES = (*TERMS, "total")

STYLE = """
body { font: 14px/1.4 system-ui, sans-serif; margin: 24px; color: #222; }
h1 { font-size: 22px; } h2 { font-size: 18px; margin-top: 28px; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 8px 0; }
.scroll { max-width: 100%; overflow-x: auto; }
td, th { border: 1px solid #ddd; padding: 3px 7px; text-align: right; white-space: nowrap; }
.scroll td:first-child, .scroll th:first-child { position: sticky; left: 0; background: #fff; min-width: 4.5em; }
.scroll th:first-child { background: #f3f3f3; }
th { background: #f3f3f3; cursor: pointer; } td.text, th.text { text-align: left; }
.warn { color: #a40; } .bad { background: #fde2e2; }
.frame { margin: 18px 0; padding-top: 6px; border-top: 1px solid #eee; }
.thumbs img { height: 180px; margin-right: 8px; border: 1px solid #ccc; } .kv td { text-align: left; }
.curves img { height: 260px; }
"""

SCRIPT = """
function sortTable(table, column) {
  const body = table.tBodies[0];
  const rows = Array.from(body.rows);
  const ascending = table.dataset.sorted !== String(column);
  rows.sort((a, b) => {
    const x = a.cells[column].dataset.value ?? a.cells[column].textContent;
    const y = b.cells[column].dataset.value ?? b.cells[column].textContent;
    const nx = parseFloat(x), ny = parseFloat(y);
    const order = (isNaN(nx) || isNaN(ny)) ? x.localeCompare(y) : nx - ny;
    return ascending ? order : -order;
  });
  rows.forEach(row => body.appendChild(row));
  table.dataset.sorted = ascending ? String(column) : "";
}
document.querySelectorAll("table.sortable").forEach(table => {
  Array.from(table.tHead.rows[0].cells).forEach(
    (cell, column) => cell.addEventListener("click", () => sortTable(table, column)));
});
const filter = document.getElementById("filter");
if (filter) {
  filter.addEventListener("input", () => {
    const text = filter.value.toLowerCase();
    document.querySelectorAll("#cars tbody tr").forEach(row => {
      row.style.display = row.textContent.toLowerCase().includes(text) ? "" : "none";
    });
  });
}
let broken = 0, pending = 0;
document.querySelectorAll("img").forEach(image => {
  if (image.complete) { if (!image.naturalWidth) broken++; return; }
  pending++;
  image.addEventListener("load", () => { pending--; });
  image.addEventListener("error", () => { pending--; broken++; });
});
window.addEventListener("load", () => {
  document.body.dataset.images = String(document.images.length);
  document.body.dataset.broken = String(broken);
  document.body.dataset.cars = String(document.querySelectorAll("#cars tbody tr").length);
  // The widest the page lays out (tests check it fits the window: wide tables scroll inside it).
  document.body.dataset.pageWidth = String(document.documentElement.scrollWidth);
});
"""


def _e(value) -> str:
    return html.escape(str(value))


def _number(value, digits: int = 2) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value:.{digits}f}"


def _table(
    head: list[str], rows: list[list], css: str = "", text_columns: int = 1, row_classes: list[str] | None = None
) -> str:
    """An HTML table; the first ``text_columns`` columns are left-aligned text."""
    cells = "".join(f'<th class="{"text" if k < text_columns else ""}">{_e(h)}</th>' for k, h in enumerate(head))
    body = []
    for index, row in enumerate(rows):
        css_row = f' class="{row_classes[index]}"' if row_classes and row_classes[index] else ""
        body.append(
            f"<tr{css_row}>"
            + "".join(f'<td class="{"text" if k < text_columns else ""}">{v}</td>' for k, v in enumerate(row))
            + "</tr>"
        )
    table = f'<table class="{css}"><thead><tr>{cells}</tr></thead><tbody>{"".join(body)}</tbody></table>'
    return f'<div class="scroll">{table}</div>'  # wide tables scroll; their first column stays


def _kitti_section(result, folder: Path, out: Path) -> str:
    from fit.evaluation.curves import plot_curves
    from fit.evaluation.kitti_eval import DIFFICULTIES, MEANINGFUL_GT

    metrics = result.ap["Car"]
    rows = []
    for metric in ("3d", "bev", "bbox", "aos"):
        for iou in metrics[metric]["R40"]:
            rows.append(
                [
                    metric,
                    iou,
                    *(_number(v) for v in metrics[metric]["R40"][iou]),
                    *(_number(v) for v in metrics[metric]["R11"][iou]),
                ]
            )
    parts = [
        "<h2>KITTI evaluation (Car)</h2>",
        _table(
            ["metric", "IoU", *(f"AP|R40 {d}" for d in DIFFICULTIES), *(f"AP|R11 {d}" for d in DIFFICULTIES)],
            rows,
            text_columns=2,
        ),
    ]
    counts = result.gt_counts.get("Car", [])
    if counts:
        parts.append(f"<p>ground-truth cars easy / moderate / hard: {' / '.join(map(str, counts))}</p>")
        few = result.small_levels("Car")
        if few:
            parts.append(
                f'<p class="warn">{", ".join(few)}: fewer than {MEANINGFUL_GT} ground-truth cars; AP|R40 samples '
                'recall at '
                "40 points and is not meaningful there.</p>"
            )
    plots = plot_curves(result, folder)
    parts.append(
        '<div class="thumbs curves">'
        + "".join(
            f'<a href="{_e(p.relative_to(out))}" target="_blank" title="open full size">'
            f'<img src="{_e(p.relative_to(out))}" alt="{_e(p.stem)}"></a>'
            for p in plots
        )
        + "</div>"
    )
    return "".join(parts)


def _quality_section(quality: dict) -> str:
    if not quality.get("matched"):
        return "<h2>Heading and size</h2><p>No fitted car matches a ground-truth car (BEV IoU 0.5, under 40 m).</p>"
    rows = [
        [
            name,
            _number(100 * quality[name]["median_rel_error"], 1) + " %",
            _number(quality[name]["pearson"]),
            _number(100 * quality[name]["pinned"], 0) + " %",
        ]
        for name in ("height", "width", "length")
    ]
    return (
        "<h2>Heading and size (what AP cannot see)</h2>"
        f"<p>{quality['matched']} fitted cars matched to ground-truth cars under 40 m (BEV IoU &ge; 0.5). "
        f"<b>Flipped front to back: {100 * quality['flip_rate']:.1f} %</b>; median heading error "
        f"{quality['median_heading_deg']:.1f} degrees. By view: "
        + ", ".join(
            f"{view} {100 * cell['flip_rate']:.1f} % of {cell['matched']}"
            for view, cell in quality["flip_by_view"].items()
            if cell["matched"]
        )
        + " (the line of sight within 30 degrees of the car's length axis is end-on, beyond 60 side-on)."
        + _margin_sentence(quality.get("flip_by_margin", []))
        + "</p>"
        + _table(
            [
                "dimension",
                "median |error| / true",
                "Pearson r, fitted vs true",
                "pinned (share within 1 cm of one value)",
            ],
            rows,
        )
    )


def _cue(car: CarFit) -> str:
    """The heading cue's chance that the car faced the other way, and whether it turned it."""
    if car.heading_cue is None:
        return "-"
    return _number(car.heading_cue, 2) + (" (turned)" if car.turned_by_cue else "")


def _size_cue(car: CarFit) -> str:
    """The size cue's length (where the fit started it) and its relative uncertainty."""
    if car.size_cue is None:
        return "-"
    return f"{_number(car.size_cue[2])} +- {100 * car.size_cue_sigma[2]:.0f} %"


def _margin_sentence(groups: list[dict]) -> str:
    if not groups:
        return ""
    return (
        " By the fit's heading margin (how much worse the best turned-round hypothesis scored), in "
        f"{len(groups)} equal groups from the least sure: "
        + ", ".join(f"{100 * g['flip_rate']:.1f} % flipped" for g in groups)
        + "; the per-car table lists each margin, so the least sure headings can be checked or dropped."
    )


def _other_classes(truth, labels, matched: set) -> dict:
    """{fit index: (class, BEV IoU)} for the fits matched to no Car that overlap a true box of
    another class (a Van, a Truck) by BEV IoU >= 0.5: KITTI does not score them as cars."""
    from fit.evaluation.box_overlap import ground_overlap

    others = np.flatnonzero(~np.isin(truth.type, ["Car", "DontCare"])) if len(truth) else np.zeros(0, int)
    free = [j for j in range(len(labels)) if j not in matched]
    if not len(others) or not free:
        return {}
    overlap = ground_overlap(
        truth.location[others],
        truth.dimensions[others],
        truth.rotation_y[others],
        labels.location[free],
        labels.dimensions[free],
        labels.rotation_y[free],
    )
    found = {}
    for column, j in enumerate(free):
        best = int(overlap[:, column].argmax())
        if overlap[best, column] >= 0.5:
            found[j] = (str(truth.type[others[best]]), float(overlap[best, column]))
    return found


def _frame_matches(truth, labels):
    """(missed true cars, spurious fits, flips, {fit index: (iou, heading error deg)}, {fit index:
    (another class, iou)}) of one frame."""
    from fit.evaluation.box_quality import heading_error, match_cars

    pairs = match_cars(truth, labels, 0.5)
    by_fit = {}
    flips = 0
    for i, j, iou in pairs:
        error = float(heading_error(labels.rotation_y[j], truth.rotation_y[i]))
        flips += error > math.pi / 2
        by_fit[j] = (iou, math.degrees(error))
    cars = int((truth.type == "Car").sum()) if len(truth) else 0
    others = _other_classes(truth, labels, set(by_fit))
    return cars - len(pairs), len(labels) - len(pairs) - len(others), flips, by_fit, others


def _run_files(out: Path) -> tuple[dict, dict, list]:
    """OUT's summary.json and manifest.json ({} when missing) and errors.jsonl's records."""

    def read(name: str) -> dict:
        try:
            value = json.loads((out / name).read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            return {}  # missing or cut short: the report shows what it can
        return value if isinstance(value, dict) else {}

    errors = []
    if (out / "errors.jsonl").is_file():
        for line in (out / "errors.jsonl").read_text(errors="replace").splitlines():
            try:
                errors.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return read("summary.json"), read("manifest.json"), [e for e in errors if isinstance(e, dict) and "frame" in e]


def _car_row(frame_id: str, k: int, car: CarFit, matched: tuple | None) -> tuple[list, bool]:
    """One car's cells of the car tables, and whether it is flipped; ``matched``: (its Car match
    (BEV IoU, heading error deg) or None, its other-class match (class, IoU) or None), None
    without ground truth."""
    row = [
        _e(frame_id),
        k,
        _number(car.score_3d, 3),
        _number(car.score_2d, 3),
        *(_number(v) for v in car.dimensions),
        _number(car.location[2], 1),
        _number(math.degrees(car.rotation_y), 0),
        _e(car.hypothesis),
        _number(car.heading_margin, 4),
        _cue(car),
        _size_cue(car),
        _e(" ".join(car.cut_edges)) if car.truncated else "-",
        "-" if car.steps is None else f"{car.steps} / {car.hypotheses_scored}",
        *(_number(car.losses.get(name), 3) for name in LOSSES),
    ]
    if matched is None:
        return row, False
    match, other = matched
    if match:
        row += [_number(match[0]), _number(match[1], 0)]
    elif other:
        row += [f"{_e(other[0])} {_number(other[1])} (not a Car)", "-"]
    else:
        row += ["no match", "-"]
    return row, bool(match and match[1] > 90)


def _frame_note(record: dict, score: int | None) -> str:
    """A frame heading's notes: its missed, spurious or flipped cars (``score``, None without
    ground truth), its dropped detections, and how its road and map calibration were chosen
    (``fit.observe.choose_road``)."""
    note = f" &middot; {score} missed, spurious or flipped" if score is not None else ""
    dropped = record.get("dropped", [])
    note += f" &middot; {len(dropped)} detections dropped" if dropped else ""
    road = record.get("road") or {}
    if road:
        note += f" &middot; map: {_e(road.get('map', '-'))}, road {_e(road.get('plane', '-'))}"
    return note


def build_report(out: Path, truth_dir: Path | None = None) -> Path:
    """Write ``out/report.html`` (see the module docstring) and return its path."""
    from data_tools.kitti import read_labels

    out = Path(out)
    summary, manifest, errors = _run_files(out)
    records, unreadable = run_records(out)
    frame_ids = list(records)
    cars = {f: records[f]["cars"] for f in frame_ids}
    labels = {f: read_labels(out / "data" / f"{f}.txt") for f in frame_ids}
    truth = {}
    if truth_dir is not None:
        truth = {
            f: read_labels(Path(truth_dir) / f"{f}.txt", lenient=True)
            for f in frame_ids
            if (Path(truth_dir) / f"{f}.txt").is_file()
        }
    folder = out / FILES
    folder.mkdir(exist_ok=True)

    parts = [f"<h1>monodr fit report: {_e(out.name)}</h1>"]
    run_rows = [
        [
            "frames fitted",
            f"{summary.get('frames', len(frame_ids))} of {summary.get('frames_in_split', '?')} in the split",
        ],
        ["cars fitted", summary.get("cars", sum(len(c) for c in cars.values()))],
        ["detections dropped", summary.get("dropped_detections", "-")],
        ["failed frames", len(errors)],
        ["unreadable frame records (a rerun refits them)", _e(", ".join(unreadable) or "none")],
        ["seconds a frame", _number(summary.get("seconds_per_frame"), 1)],
        ["device", _e(summary.get("device", "-"))],
        ["monodr version", _e(summary.get("version", "-"))],
        ["weights", _e(manifest.get("weights", {}).get("path", "-"))],
        ["weights SHA-256", _e(manifest.get("weights", {}).get("sha256", "-"))],
    ]
    parts.append("<h2>Run</h2>" + _table(["item", "value"], [[_e(k), v] for k, v in run_rows], "kv", 2))
    if manifest.get("config"):
        config_rows = [[_e(k), _e(v)] for k, v in manifest["config"].items()]
        parts.append(
            "<details><summary>fit config</summary>" + _table(["key", "value"], config_rows, "kv", 2) + "</details>"
        )
    if errors:
        parts.append(
            "<h2>Failed frames</h2>"
            + _table(["frame", "reason"], [[_e(e["frame"]), _e(e["error"])] for e in errors], text_columns=2)
        )

    scores = {}
    fit_matches, other_matches = {}, {}
    if truth:
        from fit.evaluation.box_quality import collect_matches, quality_table
        from fit.evaluation.kitti_eval import evaluate

        ids = sorted(truth)
        result = evaluate(truth, {f: labels[f] for f in ids}, ids, classes=["Car"], ious=[0.7, 0.5])
        parts.append(_kitti_section(result, folder, out))
        margins = {f: heading_margins(cars[f]) for f in ids if f in cars}
        parts.append(_quality_section(quality_table(collect_matches(truth, labels, ids, 0.5, 40.0, margins))))
        for f in ids:
            missed, spurious, flips, by_fit, others = _frame_matches(truth[f], labels[f])
            scores[f] = missed + spurious + flips
            fit_matches[f] = by_fit
            other_matches[f] = others
    order = sorted(frame_ids, key=lambda f: (-scores.get(f, 0), f))

    head = [
        "frame",
        "car",
        "score 3D",
        "score 2D",
        "h",
        "w",
        "l",
        "z (m)",
        "yaw (deg)",
        "hypothesis",
        "heading margin",
        "heading cue",
        "size cue l",
        "cut at",
        "steps / scored",
        *LOSSES,
    ]
    if truth:
        head += ["BEV IoU", "yaw error (deg)"]
    all_rows, all_classes = [], []
    frame_parts = ["<h2>Frames" + (" (worst first: missed + spurious + flipped cars)" if truth else "") + "</h2>"]
    for f in order:
        rows, classes = [], []
        finite = [c for c in cars[f] if c.finite]
        for k, car in enumerate(finite):
            matched = (fit_matches[f].get(k), other_matches[f].get(k)) if truth and f in fit_matches else None
            row, flipped = _car_row(f, k, car, matched)
            rows.append(row)
            classes.append("bad" if flipped else "")
        all_rows += rows
        all_classes += classes
        pictures = [p for p in (f"viz/{f}.png", f"viz/{f}_bev.png") if (out / p).is_file()]
        links = (f'<a href="{p}" target="_blank" title="full size"><img src="{p}" alt="{p}"></a>' for p in pictures)
        thumbs = "".join(links) or "<p>(no pictures: run with --viz)</p>"
        note = _frame_note(records[f], scores.get(f))
        frame_parts.append(
            f'<div class="frame" id="frame-{_e(f)}"><h3>frame {_e(f)}: {len(finite)} cars{note}</h3>'
            f'<div class="thumbs">{thumbs}</div>' + (_table(head, rows, "", 1, classes) if rows else "") + "</div>"
        )
    parts.append(
        '<h2>Every car</h2><p>Click a column head to sort; type to filter. '
        + ("Rows in red are flipped front to back. " if truth else "")
        + '<input id="filter" placeholder="filter, e.g. 000012"></p>'
    )
    parts.append(_table(head, all_rows, "sortable", 1, all_classes).replace("<table", '<table id="cars"', 1))
    parts += frame_parts
    page = (
        f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>monodr report: {_e(out.name)}</title>'
        f"<style>{STYLE}</style></head><body>{''.join(parts)}<script>{SCRIPT}</script></body></html>"
    )
    path = out / REPORT
    atomic_write_text(path, page)
    return path


__all__ = ["REPORT", "build_report"]
