"""fit-kitti's report.html, opened as a person would: in a real (headless) browser."""

import json
import shutil
import subprocess

import pytest
import torch
import yaml

from fit.commands.fit_kitti import main as fit_kitti
from fit.commands.fit_report import main as fit_report
from prior.decoder import Decoder, DecoderConfig
from prior.weights import save_decoder

from tests.fit.synthetic_frame import write_frames

SMALL = DecoderConfig(grid_size=4, texture_size=8, texture_widths=(4, 4), shape_widths=(8,))
BROWSERS = ("chromium-headless-shell", "chromium")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A two-frame fit with --viz, ground truth in label_2, so every part of the report is there."""
    root = tmp_path_factory.mktemp("report")
    torch.manual_seed(0)
    decoder = Decoder(SMALL).eval()
    weights = save_decoder(decoder, root / "w.safetensors")
    write_frames(root / "kitti", decoder, 2)
    (root / "val.txt").write_text("000000\n000001\n")
    (root / "fast.yaml").write_text(yaml.safe_dump({"steps": 2}))
    out = root / "out"
    assert (
        fit_kitti(
            [
                "--kitti-root",
                str(root / "kitti"),
                "--split",
                str(root / "val.txt"),
                "--detections",
                str(root / "kitti" / "detections"),
                "--depth",
                str(root / "kitti" / "depth"),
                "--out",
                str(out),
                "--weights",
                str(weights),
                "--config",
                str(root / "fast.yaml"),
                "--viz",
                "--no-progress",
                "--workers",
                "1",
            ]
        )
        == 0
    )
    return root, out


def browser() -> str:
    for name in BROWSERS:
        if shutil.which(name):
            return shutil.which(name)
    pytest.skip(f"no headless browser ({' or '.join(BROWSERS)}); `make setup` installs chromium-headless-shell")


def open_page(path, *flags) -> subprocess.CompletedProcess:
    return subprocess.run(
        [
            browser(),
            "--no-sandbox",
            "--disable-gpu",
            "--hide-scrollbars",
            "--enable-logging=stderr",
            "--v=0",
            "--virtual-time-budget=5000",
            *flags,
            path.as_uri(),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_report_loads_with_every_image_and_every_car(run, tmp_path):
    _, out = run
    page = out / "report.html"
    text = page.read_text()
    assert "http://" not in text and "https://" not in text  # offline: nothing to fetch
    cars = sum(len(json.loads(p.read_text())["cars"]) for p in (out / "frames").glob("*.json"))
    shown = open_page(page, "--dump-dom")
    assert shown.returncode == 0, shown.stderr[-2000:]
    assert ":CONSOLE" not in shown.stderr, [line for line in shown.stderr.splitlines() if ":CONSOLE" in line]
    body = shown.stdout[shown.stdout.index("<body") :].split(">", 1)[0]
    images = text.count("<img ")
    assert images >= 6  # two overlays, two bird's-eye views, two precision-recall plots
    assert f'data-images="{images}"' in body and 'data-broken="0"' in body and f'data-cars="{cars}"' in body, body
    narrow = open_page(page, "--dump-dom", "--window-size=1400,900")
    width = int(narrow.stdout.split('data-page-width="', 1)[1].split('"', 1)[0])
    assert width <= 1400, f"the page lays out {width} px wide in a 1400 px window: a table runs off it"
    assert 'class="scroll"' in text and 'target="_blank"' in text  # wide tables scroll; pictures open full size
    shot = tmp_path / "shot.png"
    taken = open_page(page, f"--screenshot={shot}", "--window-size=1280,1400")
    assert taken.returncode == 0 and shot.is_file(), taken.stderr[-2000:]
    import cv2

    picture = cv2.imread(str(shot))
    assert picture.shape[:2] == (1400, 1280) and picture.std() > 20  # not a blank page


def test_report_holds_the_kitti_table_flips_and_per_car_rows(run):
    _, out = run
    text = (out / "report.html").read_text()
    for expected in (
        "KITTI evaluation (Car)",
        "AP|R40 moderate",
        "AP|R11 hard",
        "Heading and size",
        "fewer than 40 ground-truth cars",
        "report_files/pr_car_0.70.png",
        "viz/000001_bev.png",
        'id="cars"',
        "heading margin",  # the car table's column
        "cut at",  # the edges that cut a car, a column too
        "steps / scored",  # each car's steps and hypothesis scorings
        "map: estimate (valid on",  # each frame's road choice
        "By the fit's heading margin",  # flips by margin, with ground truth
    ):
        assert expected in text, expected
    assert (
        text.count('<tr><td class="text">000000</td>') + text.count('<tr class="bad"><td class="text">000000</td>') >= 2
    )


def test_fit_report_rebuilds_it_and_refuses_other_folders(run, tmp_path, capsys):
    root, out = run
    (out / "report.html").unlink()
    assert fit_report([str(out)]) == 0
    text = (out / "report.html").read_text()
    assert "KITTI evaluation" not in text and "Every car" in text  # no --gt: no scores
    assert fit_report([str(out), "--gt", str(root / "kitti" / "label_2")]) == 0
    assert "KITTI evaluation" in (out / "report.html").read_text()
    assert fit_report([str(tmp_path)]) == 2
    assert "not a fit-kitti output folder" in capsys.readouterr().err


def test_a_fit_on_a_van_says_so_rather_than_no_match():
    from data_tools.kitti import parse_labels
    from fit.report.page import _frame_matches

    truth = parse_labels(
        "Car 0 0 0 100 100 200 180 1.5 1.6 3.9 -4.0 1.6 20.0 0\nVan 0 0 0 300 90 420 180 2.2 1.9 5.0 4.0 1.6 20.0 0\n"
    )
    fits = parse_labels(
        "Car 0 0 0 101 100 200 180 1.5 1.6 3.9 -4.0 1.6 20.2 0 0.9\n"
        "Car 0 0 0 301 95 420 180 1.9 1.8 4.6 4.0 1.6 20.1 0 0.8\n"
        "Car 0 0 0 600 95 700 180 1.5 1.6 3.9 12.0 1.6 20.0 0 0.3\n"
    )
    missed, spurious, flips, by_fit, others = _frame_matches(truth, fits)
    assert set(by_fit) == {0} and set(others) == {1} and others[1][0] == "Van"
    assert (missed, spurious, flips) == (0, 1, 0)  # the van's fit is not counted spurious, the third is
