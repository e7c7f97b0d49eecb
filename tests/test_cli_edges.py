"""Every validated range's end values through ``python -m drake_deepmpc run``
and ``sweep``: a value the config accepts runs to the end, or stops before
the simulation with one line naming what to change; never a traceback."""

import csv
import json
import math

import numpy as np
import pytest

from drake_deepmpc.__main__ import main
from drake_deepmpc.config import replace
from drake_deepmpc.experiments.config import load_config
from drake_deepmpc.experiments.sweep import format_summary, sweep

STEPS = 4
# Just inside an open end: (0, 1) is run at TINY and 1 − TINY.
TINY = 1e-6
U_MAX = 10.0  # the paper's force_max, the limit of learning_authority
NO_PLAN = "the reference governor (eq. 8) found no trajectory"

# (id, the YAML of the config, the error the run may stop with: None when it
# must run to the end). Open ends (0, ...) are run just inside.
EDGES = [
    ("learning_authority=0", "controller: {learning_authority: 0.0}", None),
    (
        "learning_authority=0,l1",
        "controller: {learning_authority: 0.0, learning: {projection: l1}}",
        None,
    ),
    (
        "learning_authority=max",
        f"controller: {{learning_authority: {U_MAX * (1 - TINY)}}}",
        NO_PLAN,
    ),
    ("mpc.horizon=1", "controller: {mpc: {horizon: 1}}", None),
    (
        "mpc.weights=0",
        "controller: {mpc: {state_weights: [0, 0, 0, 0, 0], "
        "terminal_weights: [0, 0, 0, 0, 0]}}",
        None,
    ),
    (
        "mpc.input_weights=tiny",
        f"controller: {{mpc: {{input_weights: [{TINY}, {TINY}]}}}}",
        None,
    ),
    (
        "governor.horizon=1",
        "controller: {governor: {horizon: 1}}",
        NO_PLAN,
    ),
    ("governor.tightening=1", "controller: {governor: {tightening: 1.0}}", None),
    (
        "governor.tightening=tiny",
        f"controller: {{governor: {{tightening: {TINY}}}}}",
        "lies outside the tightened X_r",
    ),
    (
        "governor.tightening_center=setpoint",
        "controller: {governor: {tightening: 0.5, tightening_center: setpoint}}",
        None,
    ),
    ("governor.replan_delay=0", "controller: {governor: {replan_delay: 0}}", None),
    (
        "learning.adaptation_rate=tiny",
        f"controller: {{learning: {{adaptation_rate: {TINY}}}}}",
        None,
    ),
    (
        "learning.adaptation_rate=1-tiny",
        f"controller: {{learning: {{adaptation_rate: {1 - TINY}}}}}",
        None,
    ),
    (
        "learning.smallest_rounds",
        "controller: {learning: {hidden_sizes: [1], training_period: 1, "
        "transfer_delay: 1, sgd_iterations: 1, batch_size: 1, buffer_capacity: 1, "
        "novelty_threshold: 0.0}}",
        None,
    ),
    (
        "learning.transfer_delay=training_period",
        "controller: {learning: {training_period: 2, transfer_delay: 2}}",
        None,
    ),
    (
        "learning.tiny_rates",
        f"controller: {{learning: {{training_period: 1, sgd_learning_rate: {TINY}, "
        f"max_parameter_magnitude: {TINY}}}}}",
        None,
    ),
    ("observer.gain=1", "controller: {observer: {gain: 1.0}}", None),
    ("observer.gain=tiny", f"controller: {{observer: {{gain: {TINY}}}}}", None),
    ("mpc_failure_warning=0", "mpc_failure_warning: 0.0", None),
    ("mpc_failure_warning=1", "mpc_failure_warning: 1.0", None),
    ("deadline=tiny", f"deadline: {TINY}", None),
    ("measurement_noise=0", "measurement_noise: [0, 0, 0, 0, 0]", None),
    (
        "model.disturbance_zero",
        "model: {disturbance_scale: 0.0, disturbance_sine_amplitude: 0.0, "
        "disturbance_sine_frequency: 0.0}",
        None,
    ),
    (
        "model.jump_at_0",
        "model: {disturbance_jump: [1.0, -1.0], disturbance_jump_sample: 0}",
        None,
    ),
    ("model.input_delay_and_lag", "model: {input_delay: 0, input_lag: 0.0}", None),
    # The robot's (0, inf) ends: a robot of 1 mg or 1e-6 kg m² is accepted and
    # driven to the end (its state leaves X by orders of magnitude, finite);
    # the others leave the governor no trajectory.
    ("model.mass=tiny", f"model: {{mass: {TINY}}}", None),
    ("model.inertia=tiny", f"model: {{inertia: {TINY}}}", None),
    ("model.wheel_distance=tiny", f"model: {{wheel_distance: {TINY}}}", NO_PLAN),
    ("model.time_step=tiny", f"model: {{time_step: {TINY}}}", NO_PLAN),
    ("model.force_max=min", f"model: {{force_max: {0.6 * (1 + TINY)}}}", NO_PLAN),
    (
        "governor.solver.tolerance=tiny",
        "controller: {governor: {solver: !Sqp {tolerance: 1.0e-12}}}",
        None,
    ),
]


def _run(tmp_path, yaml_text, *options):
    path = tmp_path / "edge.yaml"
    path.write_text(yaml_text + "\n")
    out = tmp_path / "out"
    return main(
        [
            "run",
            str(path),
            "--steps",
            str(STEPS),
            "--out",
            str(out),
            "--quiet",
            *options,
        ]
    )


@pytest.mark.parametrize(
    ("yaml_text", "error"), [e[1:] for e in EDGES], ids=[e[0] for e in EDGES]
)
def test_an_end_of_a_validated_range_runs(tmp_path, capsys, yaml_text, error):
    status = _run(tmp_path, yaml_text)
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    if error is None:
        assert status == 0, captured.err
        metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
        assert set(metrics) == {"tube", "deep", "observer", "hybrid"}
        for name, values in metrics.items():
            assert math.isfinite(values["tracking_rms"]), name
            assert values["max_abs_u"] <= U_MAX + 1e-9, name
    else:
        assert status == 2 and error in captured.err
        assert len(captured.err.strip().splitlines()) == 1


def test_algorithm1_at_its_smallest_runs(tmp_path, capsys):
    yaml_text = "authority_estimation: {trajectories: 1, steps: 1, margin: 1.0}"
    assert _run(tmp_path, yaml_text, "--ua-max", "auto") == 0
    assert "Algorithm 1: w_max" in capsys.readouterr().out


def test_a_sweep_whose_grid_includes_zero_completes_with_the_l1_ball(tmp_path, capsys):
    args = ["sweep", "--ua-values", "0", "0.6", "--projections", "l1", "--seeds", "1"]
    args += ["--steps", str(STEPS), "--jobs", "1", "--out", str(tmp_path), "--quiet"]
    assert main(args) == 0
    with (tmp_path / "sweep.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [(r["ua_max"], r["feasible"], r["error"]) for r in rows] == [
        ("0.0", "1", ""),
        ("0.6", "1", ""),
    ]
    summary = capsys.readouterr().out.splitlines()
    zero = next(line for line in summary if line.split()[:3] == ["l1", "1", "0.000"])
    assert zero.split()[3:5] == ["1", "1"]  # one run, one ok


def test_a_point_that_raises_is_a_row_with_its_error_counted_not_ok():
    config = load_config()
    # A network factory that raises a TypeError when Deep MPC is built: not
    # one of the errors a run expects.
    learning = replace(config.controller.learning, network="operator:truediv")
    config = replace(
        config,
        steps=STEPS,
        controller=replace(config.controller, learning=learning),
        authority_estimation=replace(
            config.authority_estimation, trajectories=1, steps=STEPS
        ),
    )
    result = sweep(config, (0.0, 0.6), (0,), executor=None, progress=False)
    assert [r["ua_max"] for r in result.rows] == [0.0, 0.6]  # the sweep went on
    for row in result.rows:
        assert row["error"].startswith("TypeError")
        assert row["feasible"] == 0 and np.isnan(row["deep_tracking_rms"])
        assert "the run raised TypeError" in row["report"]
    lines = format_summary(result, config.steps).splitlines()
    counts = [line.split()[3:5] for line in lines[2:4]]
    assert counts == [["1", "0"], ["1", "0"]]  # one run, none ok
