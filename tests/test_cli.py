import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from drake_deepmpc import configs
from drake_deepmpc.__main__ import argument_parser, configure, main
from drake_deepmpc.closed_loop import DeadlineWarning


def test_run_writes_metrics_logs_and_figures(tmp_path, capsys):
    html = tmp_path / "run.html"
    args = ["run", "--steps", "8", "--out", str(tmp_path), "--quiet"]
    assert main([*args, "--meshcat-html", str(html)]) == 0
    captured = capsys.readouterr()
    assert "sample" not in captured.err  # --quiet: no progress bar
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
            "controller_step_ms_p99",
            "controller_step_ms_max",
            "deadline_misses",
            "training_wait_ms_max",
            "mpc_statuses",
            "reference_cost",
        }
        log = np.load(tmp_path / f"{name}.npz")
        assert log["states"].shape == (9, 5)
    assert set(metrics) == {"tube", "deep", "observer", "hybrid"}
    assert metrics["observer"]["ua_peak_ratio"] <= 1 + 1e-9
    assert set(metrics["deep"]) >= {
        "utilde_rms",
        "projection_active_fraction",
        "ua_max",
        "training_round_ms_max",
        "training_overruns",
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


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def _drive(bar, samples):
    for _ in range(samples):
        bar.update()
    bar.close()


def test_progress_bar_draws_on_a_terminal():
    from drake_deepmpc.closed_loop import ProgressBar

    terminal = _Terminal()
    _drive(ProgressBar("deep", steps=4, file=terminal), 4)
    text = terminal.getvalue()
    assert "deep" in text and "4/4" in text


def test_progress_bar_is_silent_when_not_a_terminal():
    from drake_deepmpc.closed_loop import ProgressBar

    log = io.StringIO()  # e.g. `make demo > log`: no bar redraws in it
    _drive(ProgressBar("deep", steps=4, file=log), 4)
    assert log.getvalue() == ""


def test_config_command_prints_every_field(capsys):
    assert main(["config"]) == 0
    out = capsys.readouterr().out
    for field in ("steps: 100", "mass: 15.0", "horizon: 100", "buffer_capacity: 40"):
        assert field in out


def test_unknown_solver_is_refused_with_the_choices(capsys):
    assert main(["run", "--solver", "cplex"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--solver" in err[0] and "clarabel" in err[0]


def test_a_run_whose_solver_fails_warns_and_records_the_statuses(tmp_path, capsys):
    config = tmp_path / "config.yaml"
    config.write_text(
        "controller: {mpc: {solver: !Snopt {options: {Major iterations limit: 1}}}}\n"
    )
    args = ["run", str(config), "--steps", "6", "--ua-max", "3", "--quiet"]
    assert main([*args, "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    warnings = [line for line in out.splitlines() if "solver snopt failed" in line]
    assert len(warnings) == 4  # tube, deep, observer and hybrid
    assert "IterationLimit ×" in warnings[0] and "of 6 samples" in warnings[0]
    # The authority is not blamed for the solver's failures.
    assert "Lower the learning authority" not in out
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    for name in ("tube", "deep", "observer"):
        statuses = metrics[name]["mpc_statuses"]
        assert sum(statuses.values()) == 6
        assert statuses.get("IterationLimit", 0) == metrics[name]["mpc_failures"] > 0


def test_a_clean_run_gives_no_solver_warning(tmp_path, capsys):
    args = ["run", "--steps", "3", "--solver", "clarabel", "--quiet"]
    assert main([*args, "--out", str(tmp_path)]) == 0
    assert "failed in" not in capsys.readouterr().out
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["deep"]["mpc_statuses"] == {"SolutionFound": 3}


def test_projection_option_reaches_the_config(capsys):
    args = argument_parser().parse_args(["run", "--projection", "l1", "--ua-max", "3"])
    config, _ = configure(args)
    assert config.controller.learning.projection == "l1"
    assert config.controller.learning_authority == 3.0
    assert main(["run", "--projection", "linf"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--projection" in err[0] and "l1" in err[0]


def test_selection_option_reaches_the_config(capsys):
    args = argument_parser().parse_args(["run", "--selection", "features"])
    assert configure(args)[0].controller.learning.selection == "features"
    args = argument_parser().parse_args(["run", "--projection", "l1"])
    assert configure(args)[0].controller.learning.selection == "state"
    assert main(["run", "--selection", "phi"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--selection" in err[0] and "features" in err[0]


def test_a_run_whose_sqp_does_not_converge_warns_and_counts_it(tmp_path, capsys):
    config = tmp_path / "config.yaml"
    config.write_text(
        "controller: {mpc: {solver: !Sqp {iterations: 1, tolerance: 1.0e-10}}}\n"
    )
    args = ["run", str(config), "--steps", "6", "--ua-max", "3", "--quiet"]
    assert main([*args, "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    warnings = [line for line in out.splitlines() if "did not converge" in line]
    assert len(warnings) == 4  # tube, deep, observer and hybrid
    assert "status NotConverged" in warnings[0] and "applied the last" in warnings[0]
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    for name in ("tube", "deep", "observer"):
        assert metrics[name]["mpc_failures"] == 0
        assert metrics[name]["mpc_not_converged"] >= 3
        statuses = metrics[name]["mpc_statuses"]
        assert statuses["NotConverged"] == metrics[name]["mpc_not_converged"]


def test_a_run_that_misses_its_deadline_warns_with_the_times_and_the_fix(tmp_path):
    config = tmp_path / "config.yaml"
    config.write_text(
        "deadline: 1.0e-6\ncontroller: {learning: {training_worker: thread}}\n"
    )
    args = ["run", str(config), "--steps", "3", "--solver", "daqp", "--quiet"]
    with pytest.warns(DeadlineWarning) as seen:
        assert main([*args, "--out", str(tmp_path)]) == 0
    warnings = [str(w.message) for w in seen if w.category is DeadlineWarning]
    assert len(warnings) == 4  # every controller
    assert "3 of 3 samples of tube_mpc_controller missed their 0.001 ms" in warnings[0]
    assert "p99" in warnings[0]
    # Training in a thread is a fix for a learner only.
    assert "learning.training_worker: process" not in warnings[0]
    assert "learning.training_worker: process" in warnings[1]
    assert "mpc.solver: daqp" not in warnings[0]  # already the real-time backend
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["tube"]["deadline_misses"] == 3


def test_version_is_the_package_version(capsys):
    import drake_deepmpc

    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0
    printed = capsys.readouterr().out.split()
    assert printed == ["drake_deepmpc", drake_deepmpc.__version__]


def test_run_help_lists_every_config_the_package_ships(capsys):
    shipped = sorted(p.name for p in Path(configs.__file__).parent.glob("*.yaml"))
    assert len(shipped) >= 6
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    for name in shipped:
        assert name in help_text
    assert "paper.yaml (the default)" in help_text
def test_a_bad_yaml_is_refused_before_anything_is_printed(tmp_path, capsys):
    """The controller section is checked against the robot before the run
    prints its first line (u^a_max = ...)."""
    config = tmp_path / "bad.yaml"
    for section, field in [
        ("{mpc: {solver: daqpp}}", "mpc.solver='daqpp' is invalid"),
        ("{mpc: {input_weights: [1.0]}}", "mpc.input_weights"),
        ("{governor: {tightening: 2}}", "governor.tightening"),
    ]:
        config.write_text(f"controller: {section}\n")
        for command in ("run", "sweep"):
            assert main([command, str(config), "--out", str(tmp_path)]) == 2
            captured = capsys.readouterr()
            assert captured.out == ""
            assert field in captured.err
