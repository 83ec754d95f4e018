"""Every console command answers --help and rejects a bad argument with a one-line error."""
import pytest

from data_tools.make_cars_cli import main as make_cars
from data_tools.render_views_cli import main as render_views
from data_tools.synth_kitti_cli import main as synth_kitti
from fit.eval_cli import main as eval_kitti


@pytest.mark.parametrize("command, usage", [(eval_kitti, "eval-kitti"), (make_cars, "make-cars"),
                                            (render_views, "render-views"), (synth_kitti, "synth-kitti")])
def test_help_and_bad_arguments(command, usage, capsys):
    with pytest.raises(SystemExit) as done:
        command(["--help"])
    assert done.value.code == 0
    assert f"usage: {usage}" in capsys.readouterr().out
    with pytest.raises(SystemExit) as done:
        command(["--no-such-option"])
    assert done.value.code == 2
    assert "error:" in capsys.readouterr().err
