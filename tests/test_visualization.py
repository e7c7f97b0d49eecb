import shutil

import numpy as np
import pytest

from drake_deepmpc.closed_loop import SimulationLog
from drake_deepmpc.controllers import build_tube_mpc_controller
from drake_deepmpc.experiments.paper import RunResult
from drake_deepmpc.visualization import render_diagram, save_meshcat_html, start_meshcat


def test_render_diagram_skips_cleanly_without_graphviz(
    robot, controller_config, tmp_path, monkeypatch, capsys
):
    controller = build_tube_mpc_controller(robot, controller_config)
    monkeypatch.setattr(shutil, "which", lambda name: None)
    assert render_diagram(controller, tmp_path / "c.svg") is None
    assert "Graphviz" in capsys.readouterr().out
    assert not (tmp_path / "c.svg").exists()


@pytest.mark.skipif(shutil.which("dot") is None, reason="Graphviz is not installed")
def test_render_diagram_writes_svg(robot, controller_config, tmp_path):
    controller = build_tube_mpc_controller(robot, controller_config)
    path = render_diagram(controller, tmp_path / "c.svg")
    assert "tracking_mpc" in path.read_text()


def test_meshcat_recording_saves_standalone_html(robot, tmp_path):
    states = np.linspace(robot.initial_state, robot.state_setpoint, 6)
    log = SimulationLog(np.arange(5) * 0.05, states, {})
    result = RunResult("deep", log, {}, states)
    meshcat = start_meshcat()
    assert meshcat.web_url().startswith("http://localhost")
    empty = len(meshcat.StaticHtml())
    path = save_meshcat_html(robot, {"deep": result}, tmp_path / "run.html", meshcat)
    for name in ("robots/deep/body", "lane/crop_row_left", "lane/reference"):
        assert meshcat.HasPath(f"/drake/{name}")
    html = path.read_text()
    assert html.startswith("<!DOCTYPE html>")
    assert len(html) > empty + 1000  # the scene and the recording are embedded
