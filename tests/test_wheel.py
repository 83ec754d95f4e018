"""A built wheel works outside the checkout: configs and weights are package data.

Builds the wheel, installs it (without dependencies) into a fresh venv in a temporary folder
that reaches the test environment's libraries only as a plain path entry (so the checkout's
editable install is not seen), and runs the installed commands there: make-cars and synth-kitti
make a two-frame set, fit-kitti fits it with the shipped default config.
"""

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # fits or trains for real: `pytest -m 'not slow'` leaves it out

ROOT = Path(__file__).resolve().parents[1]


def _run(args, cwd, env):
    done = subprocess.run([str(a) for a in args], cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, f"{args[0]} failed:\n{done.stdout[-2000:]}\n{done.stderr[-2000:]}"
    return done


@pytest.mark.skipif(os.environ.get("MONODR_SKIP_WHEEL") == "1", reason="MONODR_SKIP_WHEEL=1")
def test_wheel_installs_and_fits_outside_the_checkout(tmp_path):
    wheels, source = tmp_path / "wheels", tmp_path / "source"
    # Built from a copy of the tracked-looking tree, so the checkout gets no build/ folder.
    skip = shutil.ignore_patterns(".git", ".venv", "outputs", "build", "*.egg-info", "__pycache__", ".pytest_cache")
    shutil.copytree(ROOT, source, ignore=skip)
    _run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", wheels, source],
        source,
        os.environ,
    )
    (wheel,) = wheels.glob("monodr-*.whl")
    fresh = tmp_path / "fresh"
    venv.create(fresh, with_pip=False)
    python = fresh / "bin" / "python"
    site = Path(
        subprocess.check_output(
            [python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], text=True
        ).strip()
    )
    # The dependencies come from the test environment's site-packages, read as a plain path:
    # its .pth files (the editable install's finder among them) are not processed there.
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    _run([sys.executable, "-m", "pip", "--python", python, "install", "--no-deps", "-q", wheel], tmp_path, os.environ)
    work = tmp_path / "work"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH",)}
    env["PYOPENGL_PLATFORM"] = "osmesa"
    where = _run(
        [python, "-c", "import configs, fit, prior; print(fit.__file__); print(configs.config_path('fit.yaml'))"],
        work,
        env,
    ).stdout.split()
    assert all(Path(p).is_relative_to(fresh) for p in where), where  # the installed copy, not the checkout
    bin_ = fresh / "bin"
    _run([bin_ / "make-cars", "--out", work / "cars", "--count", "3", "--seed", "5", "--sheet", "0"], work, env)
    _run(
        [bin_ / "synth-kitti", "--out", work / "synth", "--frames", "2", "--seed", "3", "--cars", work / "cars"],
        work,
        env,
    )
    training = work / "synth" / "training"
    fit_args = [
        "--kitti-root",
        training,
        "--split",
        work / "synth" / "ImageSets" / "val.txt",
        "--detections",
        training / "detections.json",
        "--depth",
        training / "depth",
    ]
    _run(
        [
            bin_ / "fit-kitti",
            *fit_args,
            "--out",
            work / "fit",
            "--set",
            "steps=2",
            "--no-progress",
        ],
        work,
        env,
    )
    assert sorted(p.name for p in (work / "fit" / "data").iterdir()) == ["000000.txt", "000001.txt"]
    manifest = json.loads((work / "fit" / "manifest.json").read_text())
    assert manifest["config"]["steps"] == 2 and manifest["config"]["depth_init"] == "median"  # fit.yaml's default
    assert (work / "fit" / "report.html").is_file()
    # A shipped config by name, from the wheel (work is no checkout: no configs/ folder beside it).
    kitti = [bin_ / "fit-kitti", *fit_args, "--out", work / "fit_kitti", "--config", "kitti"]
    _run([*kitti, "--set", "steps=2", "--max-frames", "1", "--no-progress"], work, env)
    config = json.loads((work / "fit_kitti" / "manifest.json").read_text())["config"]
    assert config["road_plane"] == "fitted" and config["steps"] == 2
