"""Every console command answers --help and rejects a bad argument with a one-line error."""

import subprocess
import sys
from pathlib import Path

import pytest

from data_tools.make_cars_cli import main as make_cars
from data_tools.render_views_cli import main as render_views
from data_tools.synth_kitti_cli import main as synth_kitti
from data_tools.lidar_depth_cli import main as lidar_depth
from fit.commands.eval_kitti import main as eval_kitti
from fit.commands.fit_kitti import main as fit_kitti
from fit.commands.lift_kitti import main as lift_kitti
from fit.commands.train_lifter import main as train_lifter
from fit.commands.train_cues import main as train_heading
from fit.commands.train_cues import size_main as train_size
from prior.train_cli import main as train_prior


@pytest.mark.parametrize(
    "command, usage",
    [
        (eval_kitti, "eval-kitti"),
        (make_cars, "make-cars"),
        (render_views, "render-views"),
        (synth_kitti, "synth-kitti"),
        (fit_kitti, "fit-kitti"),
        (train_prior, "train-prior"),
        (train_heading, "train-heading"),
        (train_size, "train-size"),
        (lidar_depth, "lidar-depth"),
        (train_lifter, "train-lifter"),
        (lift_kitti, "lift-kitti"),
    ],
)
def test_help_and_bad_arguments(command, usage, capsys):
    with pytest.raises(SystemExit) as done:
        command(["--help"])
    assert done.value.code == 0
    assert f"usage: {usage}" in capsys.readouterr().out
    assert command(["--no-such-option"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"{usage}: error: unrecognized arguments: --no-such-option (see {usage} --help)"] or (
        len(err) == 1 and err[0].startswith(f"{usage}: error: the following arguments are required")
    )


@pytest.mark.parametrize(
    "command, argv",
    [
        (make_cars, ["--count", "1", "--sheet", "0"]),
        (eval_kitti, ["--gt", ".", "--pred", ".", "--json"]),
    ],
)
def test_unwritable_output_is_one_line(command, argv, tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    target = str(blocker / "inside")
    argv = ["--out", target] + argv if command is make_cars else argv + [target + "/r.json"]
    assert command(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "error:" in err[0] and "Traceback" not in err[0]


# pyproject.toml's [project.scripts] lines, NAME = "MODULE:FUNCTION" (read by hand: tomllib is 3.11+)
SCRIPTS = (Path(__file__).resolve().parents[1] / "pyproject.toml").read_text().split("[project.scripts]")[1]
COMMAND_MODULES = [line.split('"')[1].split(":")[0] for line in SCRIPTS.split("\n[")[0].splitlines() if "=" in line]


@pytest.mark.parametrize("module", sorted(set(COMMAND_MODULES)))
def test_a_command_parses_its_arguments_before_importing_torch(module):
    """--help and argument errors must not wait seconds for torch (benchmarks/bench_startup.py
    times them); a fresh interpreter shows what importing the command module loads."""
    code = f"import sys, {module}; print('torch' in sys.modules)"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "False", f"importing {module} imports torch"
