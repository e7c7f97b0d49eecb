"""SetpointSchedule and the closed loop's ``targets``: a set-point change in
the package's own loop, from Python and from YAML."""

import json

import numpy as np
import pytest

from drake_deepmpc.__main__ import main
from drake_deepmpc.closed_loop import build_closed_loop, simulate
from drake_deepmpc.config import replace
from drake_deepmpc.controllers import build_tube_mpc_controller
from drake_deepmpc.systems.reference_governor import (
    GovernorDiagnostics,
    RefusedTargetWarning,
)
from drake_deepmpc.world.setpoint_schedule import SetpointSchedule, TargetChange

DELAY = 3  # governor.replan_delay


def moved(robot, dy):
    """The paper's x^s moved ``dy`` across the lane."""
    setpoint = robot.state_setpoint.copy()
    setpoint[1] += dy
    return setpoint


def test_the_schedule_holds_each_setpoint_from_its_time_on(robot):
    first, second = moved(robot, 0.1), moved(robot, -0.1)
    schedule = SetpointSchedule(
        robot.state_setpoint, [(0.15, first), TargetChange(0.3, list(second))]
    )
    assert schedule.num_input_ports() == 0
    context = schedule.CreateDefaultContext()
    port = schedule.GetOutputPort("target")
    expected = [robot.state_setpoint] * 3 + [first] * 3 + [second] * 4
    for k, setpoint in enumerate(expected):
        # t = k·Ts as the Simulator accumulates it (0.15000000000000002 at
        # k = 3), and a hair below: both are sample k.
        t = sum([robot.time_step] * k)
        for time in (t, max(t - 1e-12, 0.0)):
            context.SetTime(time)
            np.testing.assert_array_equal(port.Eval(context), setpoint)


@pytest.mark.parametrize(
    "changes, field",
    [
        ([(0.5, [0.0] * 4)], "targets[0].setpoint"),
        ([(-0.1, [0.0] * 5)], "targets[0].time"),
        ([(0.5, [0.0] * 5), (0.5, [0.0] * 5)], "targets[1].time"),
        ([(np.nan, [0.0] * 5)], "targets[0].time"),
        ([(0.5,)], "targets[0]"),
    ],
)
def test_a_bad_schedule_is_refused_naming_the_entry(robot, changes, field):
    with pytest.raises(ValueError, match=field.replace("[", r"\[")):
        SetpointSchedule(robot.state_setpoint, changes)


@pytest.fixture(scope="module")
def replanning_config(controller_config):
    governor = replace(controller_config.governor, replan_delay=DELAY)
    return replace(controller_config, governor=governor)


def test_a_scheduled_change_moves_the_governors_setpoint_at_its_time(
    robot, replanning_config
):
    new = moved(robot, 0.1)
    change = 10  # the sample at t = 0.5 s
    loop = build_closed_loop(
        robot,
        build_tube_mpc_controller(robot, replanning_config),
        targets=[(change * robot.time_step, new)],
    )
    log = simulate(loop, 20)
    np.testing.assert_array_equal(log["target"][:change], [robot.state_setpoint] * 10)
    np.testing.assert_array_equal(log["target"][change:], [new] * 10)
    book = GovernorDiagnostics(log["governor_diagnostics"].T)
    switch = change + 1 + DELAY
    # The request is read in sample `change`, the new plan followed from
    # the switch on.
    np.testing.assert_array_equal(book.replan_switch[change + 1 : switch], switch)
    np.testing.assert_array_equal(book.plan_start[:switch], 0)
    np.testing.assert_array_equal(book.plan_start[switch:], switch)
    governor = loop.controller.governor()
    plan = governor.get_plan(governor.GetMyContextFromRoot(log.context))
    np.testing.assert_allclose(plan.states[-1], new, atol=1e-9)
    # The package's loop keeps its timing of every sample.
    assert log.step_ms.shape == (20,) and np.all(log.step_ms > 0)


def test_a_refused_scheduled_target_ends_the_run_with_the_warning(
    robot, replanning_config
):
    outside = moved(robot, 10.0)  # far outside the lane X_r
    loop = build_closed_loop(
        robot,
        build_tube_mpc_controller(robot, replanning_config),
        targets=[(0.1, outside)],
    )
    with pytest.warns(RefusedTargetWarning, match="refused 1 target .*outside X_r"):
        log = simulate(loop, 5)
    assert GovernorDiagnostics(log["governor_diagnostics"][-1]).refused_outside == 1


def test_the_cli_reads_the_targets_from_yaml(tmp_path, capsys):
    config = tmp_path / "targets.yaml"
    config.write_text(
        "steps: 10\n"
        f"controller: {{governor: {{replan_delay: {DELAY}}}}}\n"
        "targets:\n"
        "  - {time: 0.25, setpoint: [0.0, 0.1, 0.0, -0.8, 0.0]}\n"
    )
    args = ["run", str(config), "--out", str(tmp_path), "--quiet", "--solver", "daqp"]
    assert main(args) == 0
    assert "targets" not in capsys.readouterr().err
    for name in json.loads((tmp_path / "metrics.json").read_text()):
        log = np.load(tmp_path / f"{name}.npz")
        np.testing.assert_array_equal(log["target"][4:6, 1], [0.0, 0.1])
        book = GovernorDiagnostics(log["governor_diagnostics"][-1])
        assert book.plan_start == 5 + 1 + DELAY


def test_a_yaml_schedule_of_the_wrong_size_is_refused_before_the_run(tmp_path, capsys):
    config = tmp_path / "targets.yaml"
    config.write_text("targets:\n  - {time: 0.25, setpoint: [0.0, 0.1]}\n")
    assert main(["run", str(config), "--out", str(tmp_path)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert "targets[0].setpoint" in captured.err and "5 numbers" in captured.err
