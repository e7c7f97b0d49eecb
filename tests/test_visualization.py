import shutil
import subprocess
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from matplotlib.colors import rgb_to_hsv
from matplotlib.image import imread
from pydrake.multibody.parsing import PackageMap

from drake_deepmpc import visualization
from drake_deepmpc.__main__ import main
from drake_deepmpc.closed_loop import SimulationLog
from drake_deepmpc.controllers import build_tube_mpc_controller
from drake_deepmpc.experiments.paper import RunResult
from drake_deepmpc.visualization import render_diagram, save_meshcat_html, start_meshcat
from tests.fixtures import headless_chromium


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


@pytest.mark.skipif(shutil.which("dot") is None, reason="Graphviz is not installed")
@pytest.mark.parametrize("max_depth", [0, 1])
def test_a_diagram_svg_shows_only_the_outputs_asked_for(
    robot, controller_config, max_depth
):
    controller = build_tube_mpc_controller(robot, controller_config)
    every = visualization.diagram_svg(controller, max_depth)
    shown = visualization.diagram_svg(controller, max_depth, outputs=("control",))
    assert shown.startswith("<?xml") and ">control<" in shown
    # governor_diagnostics: an exported output, and at depth 1 the governor's.
    count = every.count(">governor_diagnostics<")
    assert shown.count(">governor_diagnostics<") == count - 1
    assert "drake_deepmpc.controllers.TubeMpcController" not in shown
    assert "TubeMpcController" in shown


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


CART_POLE = "package://drake/examples/multibody/cart_pole/cart_pole.sdf"
RUNS = ("tube", "deep", "observer", "hybrid")


def _swinging_runs(steps=30):
    """A run per controller of the cart-pole: the cart over the whole rail,
    the pole swinging, each run in its own phase."""
    t = np.linspace(0.0, 3.0, steps)
    runs = {}
    for i, name in enumerate(RUNS):
        states = np.zeros((steps, 4))
        states[:, 0] = 1.5 * np.sin(2 * t + i)
        states[:, 1] = np.pi + 0.5 * np.sin(t + i)
        runs[name] = RunResult(name, SimulationLog(t[:-1], states, {}), {}, states)
    return runs


def test_robots_stand_side_by_side_their_gap_apart():
    box = (np.array([-1.0, -0.1, 0.2]), np.array([1.0, 0.1, 0.7]))
    # A row rightwards from the first, where it would stand alone; the gap
    # is ROBOT_GAP (0.25) of the widest.
    row = visualization.side_by_side([box] * 3, 0)
    np.testing.assert_allclose(
        [lower for lower, _ in row],
        [[-1.0, -0.1, 0.2], [1.5, -0.1, 0.2], [4.0, -0.1, 0.2]],
    )
    # A column downwards to the last, where it would stand alone.
    column = visualization.side_by_side([box] * 3, 2)
    np.testing.assert_allclose([upper[2] for _, upper in column], [1.95, 1.325, 0.7])


def test_a_robot_recording_of_model_text_labels_every_run(tmp_path):
    meshcat = start_meshcat()
    text = Path(PackageMap().ResolveUrl(CART_POLE)).read_text()
    runs = _swinging_runs()
    model = SimpleNamespace(time_step=0.05)
    save_meshcat_html(model, runs, tmp_path / "run.html", meshcat, robot_file=text)
    for name in RUNS:
        assert meshcat.HasPath(f"/drake/robots/{name}")
        assert meshcat.HasPath(f"/drake/labels/{name}")


def _colour_masks(png):
    """{run: the screenshot's pixels of that run's colour} (hue within 0.04,
    saturated: not Meshcat's grey background, grid or white)."""
    hsv = rgb_to_hsv(imread(png)[..., :3])
    masks = {}
    for name in RUNS:
        color = visualization.run_color(name)
        hue = rgb_to_hsv([color.r(), color.g(), color.b()])[0]
        distance = np.abs(hsv[..., 0] - hue)
        distance = np.minimum(distance, 1.0 - distance)  # hue is an angle
        masks[name] = (distance < 0.04) & (hsv[..., 1] > 0.35) & (hsv[..., 2] > 0.15)
    return masks


#: The browser window's (width, height) in pixels.
SCREEN = (960, 540)


def _screenshot(chromium, html, folder):
    """``html`` rendered by headless Chromium (WebGL by SwiftShader on the
    CPU) into a PNG. The flags are the machine notes' for this closed
    network: no background connections, a fresh profile."""
    png = folder / f"{html.stem}.png"
    subprocess.run(
        [
            *headless_chromium(chromium, folder / "chromium-profile"),
            f"--screenshot={png}",
            f"--window-size={SCREEN[0]},{SCREEN[1]}",
            # Virtual time: the page loads and plays 0.5 s of the recording,
            # however slow the machine.
            "--virtual-time-budget=500",
            html.as_uri(),
        ],
        check=True,
        capture_output=True,
        timeout=300,  # a hung browser fails the test instead of stalling CI
    )
    return png


def test_a_cart_pole_recording_shows_every_run_labelled_in_chromium(
    tmp_path, monkeypatch
):
    chromium = shutil.which("chromium")
    if chromium is None:
        pytest.skip("Chromium is not installed (.ci/run installs Debian's chromium)")
    meshcat = start_meshcat()
    monkeypatch.setattr(visualization, "start_meshcat", lambda: meshcat)
    html = tmp_path / "cart_pole.html"
    args = ["run", "cart_pole.yaml", "--steps", "40", "--quiet", "--out", str(tmp_path)]
    assert main([*args, "--meshcat-html", str(html)]) == 0
    # Offline: three.js and Meshcat are inline, the page loads no script.
    assert "<script src" not in html.read_text()
    labelled = _colour_masks(_screenshot(chromium, html, tmp_path))
    meshcat.SetProperty("/drake/labels", "visible", False)
    robots_html = tmp_path / "robots.html"
    robots_html.write_text(meshcat.StaticHtml())
    robots = _colour_masks(_screenshot(chromium, robots_html, tmp_path))
    boxes = []
    for name in RUNS:
        rows, cols = np.nonzero(robots[name])
        # The cart alone is about 50 × 30 pixels here.
        assert rows.size > 300, f"{name}'s robot is not in view ({rows.size} pixels)"
        # Wholly in view: not cut by the window's edges.
        assert 0 < rows.min() and rows.max() < SCREEN[1] - 1, name
        assert 0 < cols.min() and cols.max() < SCREEN[0] - 1, name
        boxes.append((cols.min(), cols.max(), rows.min(), rows.max()))
    # In the order of the runs, none covering another: left to right in a
    # row, or top to bottom in a column (a cart-pole that slides far stacks).
    in_a_row = all(a[1] < b[0] for a, b in zip(boxes, boxes[1:]))
    in_a_column = all(a[3] < b[2] for a, b in zip(boxes, boxes[1:]))
    assert in_a_row or in_a_column, boxes
    for name in RUNS:
        # Its label, in its colour, where its robot is not.
        label = labelled[name] & ~robots[name]
        assert label.sum() > 100, f"{name}'s label is not shown"


def test_labels_in_a_column_stand_beside_their_robots_and_no_wider():
    """The quadrotor's column: each label left of its robot's box, at most
    LABEL_WIDTH of the box's larger side wide (they were wider than the
    boxes, and the recording was mostly labels)."""
    boxes = [
        (np.array([0.0, -0.3, z]), np.array([1.4, 0.8, z + 0.9]))
        for z in (3.3, 2.2, 1.1, 0.0)
    ]
    plates = visualization.add_labels(start_meshcat(), list(RUNS), boxes, axis=2)
    for (lower, upper), (plate_lower, plate_upper) in zip(boxes, plates):
        assert plate_upper[0] < lower[0]  # beside the box, not over it
        assert lower[2] <= plate_lower[2] and plate_upper[2] <= upper[2]
        width = plate_upper[0] - plate_lower[0]
        assert width <= visualization.LABEL_WIDTH * 1.4 + 1e-9
