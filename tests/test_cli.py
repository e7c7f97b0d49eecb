import json
import subprocess
import sys

import numpy as np

from drake_deepmpc.__main__ import main


def test_run_writes_metrics_logs_and_figures(tmp_path, capsys):
    assert main(["run", "--steps", "8", "--out", str(tmp_path)]) == 0
    table = capsys.readouterr().out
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
