import json
import subprocess
import sys

import numpy as np

from drake_deepmpc.__main__ import main


def test_run_writes_metrics_logs_and_figures(tmp_path, capsys):
    html = tmp_path / "run.html"
    args = ["run", "--steps", "8", "--out", str(tmp_path), "--quiet"]
    assert main([*args, "--meshcat-html", str(html)]) == 0
    captured = capsys.readouterr()
    assert "[####" not in captured.err  # --quiet: no progress bar
    assert html.read_text().startswith("<!DOCTYPE html>")
    table = captured.out
    assert "tracking_rms" in table and "tube" in table
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    for name in metrics:
        assert set(metrics[name]) >= {
            "tracking_rms",
            "final_error",
            "max_abs_u",
            "max_state_violation",
            "mpc_failures",
            "controller_step_ms_median",
            "reference_cost",
        }
        log = np.load(tmp_path / f"{name}.npz")
        assert log["states"].shape == (9, 5)
    assert set(metrics) == {"tube", "deep"}
    assert set(metrics["deep"]) >= {
        "utilde_rms",
        "projection_active_fraction",
        "ua_max",
    }
    assert metrics["deep"]["ua_max"] == 0.6
    for figure in ("states.png", "inputs.png", "learning.png"):
        assert (tmp_path / figure).stat().st_size > 0


def test_bad_argument_exits_nonzero_with_one_line():
    result = subprocess.run(
        [sys.executable, "-m", "drake_deepmpc", "run", "--ua-max", "12"],
        capture_output=True,
        text=True,
    )
    assert result.returncode != 0
    assert "learning_authority" in result.stderr
    assert "Traceback" not in result.stderr


def test_progress_bar_draws_on_stderr(capsys):
    from pydrake.systems.framework import LeafSystem

    from drake_deepmpc.closed_loop import ProgressBar

    context = LeafSystem().CreateDefaultContext()
    bar = ProgressBar("deep", steps=4, time_step=0.5, width=8)
    for t in (0.0, 0.5, 1.0, 1.5):
        context.SetTime(t)
        bar(context)
    err = capsys.readouterr().err
    assert "deep [##......] 1/4" in err and "deep [########] 4/4" in err
