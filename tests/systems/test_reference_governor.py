import dataclasses
import os
import re
import signal
import subprocess
import sys
import textwrap
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from pydrake.examples import PendulumPlant
from pydrake.multibody.parsing import PackageMap
from pydrake.systems.analysis import InitializeParams, Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from drake_deepmpc.closed_loop import ClosedLoop, build_closed_loop, simulate
from drake_deepmpc.config import (
    GOVERNOR_SQP,
    REPLAN_WORKERS,
    replace,
)
from drake_deepmpc.controllers import (
    build_deep_mpc_controller,
    build_observer_mpc_controller,
    build_tube_mpc_controller,
)
from drake_deepmpc.models import SkidSteerRobot
from drake_deepmpc.planning import (
    REFUSAL_REASONS,
    InfeasibleReferenceError,
    setpoint_problem,
)
from drake_deepmpc.planning.replanning import REPLAN_WORKER
from drake_deepmpc.systems.reference_governor import (
    GovernorDiagnostics,
    RefusedTargetWarning,
    refused_targets_warning,
)
from drake_deepmpc.worker_process import worker_pids
from drake_deepmpc.world.alternating_target import AlternatingTarget
from drake_deepmpc.world.plant import ControlAffinePlant
from tests.fixtures import (
    PendulumSystemModel,
    PendulumWithAWeakSpot,
    UprightPendulum,
    live_plant_pendulum,
    packaged_pendulum,
    paper_controller,
    paper_governor,
    paper_mpc,
    reference_governor,
    upright_config,
)

#: The default governor's re-plans switch this many samples after the request.
DELAY = paper_governor().replan_delay


def test_ports_and_no_feedthrough(governor):
    assert [governor.get_input_port(i).get_name() for i in range(2)] == [
        "state",
        "target",
    ]
    assert governor.GetOutputPort("state_reference").size() == 11 * 5
    assert governor.GetOutputPort("input_reference").size() == 10 * 2
    assert governor.GetOutputPort("governor_diagnostics").size() == 13
    assert not governor.HasAnyDirectFeedthrough()


def test_preview_advances_and_holds_the_final_point(robot, governor, paper_plan):
    context = governor.CreateDefaultContext()
    governor.GetInputPort("state").FixValue(context, robot.initial_state)
    simulator = Simulator(governor, context)
    simulator.Initialize()
    xr = governor.GetOutputPort("state_reference").Eval(context).reshape(11, 5)
    np.testing.assert_array_equal(xr, paper_plan.states[:11])
    simulator.AdvanceTo(95.5 * robot.time_step)  # step t = 96
    xr = governor.GetOutputPort("state_reference").Eval(context).reshape(11, 5)
    ur = governor.GetOutputPort("input_reference").Eval(context).reshape(10, 2)
    np.testing.assert_array_equal(xr[:5], paper_plan.states[96:101])
    np.testing.assert_array_equal(xr[5:], np.tile(paper_plan.states[100], (6, 1)))
    np.testing.assert_array_equal(ur[:4], paper_plan.inputs[96:100])
    np.testing.assert_array_equal(ur[4:], np.tile(robot.input_setpoint, (6, 1)))


def test_plans_from_the_state_read_at_initialization(robot, governor):
    x0 = robot.initial_state + np.array([0.1, 0.05, -0.1, 0.0, 0.0])
    context = governor.CreateDefaultContext()
    governor.GetInputPort("state").FixValue(context, x0)
    Simulator(governor, context).Initialize()
    np.testing.assert_array_equal(governor.get_plan(context).states[0], x0)


@pytest.fixture(scope="module")
def governor_in_the_sample(robot, controller_config):
    """A governor whose re-plans run inside the request's sample."""
    config = replace(
        controller_config, governor=paper_governor(replan_delay=0)
    )
    return reference_governor(robot, config)


def _started(governor, robot, x0=None):
    """(context, target port value, simulator) of ``governor`` initialized
    at x_0 with the target x^s."""
    context = governor.CreateDefaultContext()
    governor.GetInputPort("state").FixValue(
        context, robot.initial_state if x0 is None else x0
    )
    target = governor.GetInputPort("target").FixValue(context, robot.state_setpoint)
    simulator = Simulator(governor, context)
    simulator.Initialize()
    return context, target, simulator


def _book(governor, context):
    return GovernorDiagnostics(
        governor.GetOutputPort("governor_diagnostics").Eval(context)
    )


def _refusals(book):
    return {r: int(getattr(book, f"refused_{r}")) for r in REFUSAL_REASONS}


NEW_TARGET = np.array([0.0, 0.2, 0.0, -0.8, 0.0])  # x^s 0.2 m across the lane


def test_replans_from_the_next_reference_point_when_the_target_changes(
    robot, governor_in_the_sample, paper_plan
):
    governor = governor_in_the_sample
    context, target, simulator = _started(governor, robot)
    simulator.AdvanceTo(9.5 * robot.time_step)  # t = 10, original plan
    target.GetMutableData().set_value(NEW_TARGET)
    simulator.AdvanceTo(10.5 * robot.time_step)  # update at t = 10 re-plans
    plan = governor.get_plan(context)
    np.testing.assert_allclose(plan.states[0], paper_plan.states[11])
    np.testing.assert_allclose(plan.states[-1], NEW_TARGET, atol=1e-9)
    xr = governor.GetOutputPort("state_reference").Eval(context).reshape(11, 5)
    np.testing.assert_allclose(xr[0], paper_plan.states[11])
    book = _book(governor, context)
    assert (book.step, book.plan_start, book.replan_switch) == (11, 11, 0)
    assert book.fallback_plans == 0 and book.replan_ms_max > 0
    assert set(_refusals(book).values()) == {0}
    assert book.plan_cost == pytest.approx(governor.get_plan(context).cost)


def _run_with_target_change(governor, robot, change_at, steps, clone_at=None):
    """Advances ``governor`` alone for ``steps`` samples, the target changed
    to NEW_TARGET at sample ``change_at``; from ``clone_at`` on, a clone of
    the context (without its background job) runs instead."""
    context, target, simulator = _started(governor, robot)
    previews = []
    for k in range(steps):
        if k == change_at:
            target.GetMutableData().set_value(NEW_TARGET)
        if k == clone_at:
            context = context.Clone()
            simulator = Simulator(governor, context)
            simulator.Initialize(InitializeParams(suppress_initialization_events=True))
        simulator.AdvanceTo((k + 0.5) * robot.time_step)
        previews.append(governor.GetOutputPort("state_reference").Eval(context).copy())
    return context, np.array(previews)


def test_a_background_replan_switches_a_fixed_number_of_samples_later(
    robot, governor, paper_plan
):
    """The target changes at t = 10: the old plan is followed until the
    switch at 10 + 1 + replan_delay, whatever the thread's timing, and the
    new plan starts there from the old plan's reference point. A fresh
    context, and a clone taken while the re-plan was pending (without its
    thread's job), follow it bit for bit."""
    switch = 10 + 1 + DELAY
    context, previews = _run_with_target_change(governor, robot, 10, switch + 3)
    book = _book(governor, context)
    assert book.plan_start == switch and book.replan_switch == 0
    plan = governor.get_plan(context)
    np.testing.assert_array_equal(plan.states[0], paper_plan.states[switch])
    np.testing.assert_allclose(plan.states[-1], NEW_TARGET, atol=1e-9)
    # Until the switch, the previews are the paper plan's.
    n = robot.num_states
    for k in range(switch):
        np.testing.assert_array_equal(
            previews[k][:n], paper_plan.states[min(k + 1, 100)]
        )
    np.testing.assert_array_equal(previews[switch - 1][:n], plan.states[0])
    np.testing.assert_array_equal(previews[switch][:n], plan.states[1])
    # The background plan is the one solved in a sample from the same start.
    alone = governor.planner.plan(paper_plan.states[switch], NEW_TARGET)
    np.testing.assert_array_equal(plan.states, alone.states)
    for clone_at in (None, 12):
        again, again_previews = _run_with_target_change(
            governor, robot, 10, switch + 3, clone_at
        )
        np.testing.assert_array_equal(again_previews, previews)
        np.testing.assert_array_equal(governor.get_plan(again).states, plan.states)


def test_two_contexts_replanning_in_two_threads_equal_the_serial_runs(
    robot, governor, switch_often
):
    """Each context's re-plans solve on its own programs (one worker thread
    serves both, in turn): the plans and previews equal the serial ones."""
    _check_two_contexts_in_two_threads(governor, robot, (5, 10), DELAY)


PROCESS_DELAY = 3  # short: the process governor's tests run few samples


@pytest.fixture(scope="module")
def process_governor(robot, governor):
    """A governor whose re-plans run in the worker process."""
    gov = paper_governor(replan_delay=PROCESS_DELAY, replan_worker="process")
    config = replace(paper_controller(), governor=gov)
    return reference_governor(robot, config, governor.default_plan)


def test_two_contexts_replanning_in_one_worker_process_equal_the_serial_runs(
    robot, process_governor, switch_often
):
    """Both contexts' re-plans run in the one worker process, in turn, on its
    programs: the plans and previews equal the serial ones."""
    _check_two_contexts_in_two_threads(process_governor, robot, (7, 8), PROCESS_DELAY)


def _check_two_contexts_in_two_threads(governor, robot, changes, delay):
    """Two contexts, the target changed at ``changes[i]`` in context i, run
    in two threads at once and one after the other: the same runs."""
    steps = max(changes) + 1 + delay + 2
    serial = [_run_with_target_change(governor, robot, k, steps) for k in changes]
    for k, (alone, _) in zip(changes, serial):
        assert _book(governor, alone).plan_start == k + 1 + delay
    results = [None, None]
    barrier = threading.Barrier(2)
    errors = []

    def run(i, change_at):
        try:
            barrier.wait()
            results[i] = _run_with_target_change(governor, robot, change_at, steps)
        except Exception as error:  # reported below, not lost in the thread
            errors.append(error)

    threads = [threading.Thread(target=run, args=(i, k)) for i, k in enumerate(changes)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert not errors
    for (context, previews), (alone, alone_previews) in zip(results, serial):
        np.testing.assert_array_equal(previews, alone_previews)
        np.testing.assert_array_equal(
            governor.get_plan(context).states, governor.get_plan(alone).states
        )
        assert _book(governor, context).plan_start == _book(governor, alone).plan_start


def test_a_target_that_is_not_finite_is_refused_once_and_the_plan_kept(
    robot, governor, paper_plan, monkeypatch
):
    """A NaN set-point once ended the process (Drake's beq.allFinite()
    assertion inside the re-plan); now it is refused before any solve,
    counted once however long it stays, and flagged in every sample it is
    on the port; the next finite target re-plans."""
    context, target, simulator = _started(governor, robot)
    bad = robot.state_setpoint + np.array([np.nan, 0.0, 0.0, 0.0, 0.0])
    target.GetMutableData().set_value(bad)
    monkeypatch.setattr(
        governor.planner,
        "plan",
        lambda *args: pytest.fail("a refused target was solved"),
    )
    refusal = []
    for k in range(3):  # the updates at t = 0, 1, 2
        simulator.AdvanceTo((k + 0.5) * robot.time_step)
        refusal.append(_book(governor, context).refusal)
    book = _book(governor, context)
    assert _refusals(book) == {
        "nonfinite": 1,
        "outside": 0,
        "not_equilibrium": 0,
        "unreachable": 0,
    }
    assert refusal == [1, 1, 1] and book.plan_start == 0
    np.testing.assert_array_equal(governor.get_plan(context).states, paper_plan.states)
    monkeypatch.undo()
    target.GetMutableData().set_value(NEW_TARGET)
    simulator.AdvanceTo((3 + 1 + DELAY + 0.5) * robot.time_step)
    np.testing.assert_allclose(
        governor.get_plan(context).states[-1], NEW_TARGET, atol=1e-9
    )
    assert _book(governor, context).refusal == 0
    fresh = governor.CreateDefaultContext()
    governor.GetInputPort("state").FixValue(fresh, robot.initial_state)
    governor.GetInputPort("target").FixValue(fresh, bad)
    with pytest.raises(
        ValueError, match="target=.* is invalid at initialization: it is not finite"
    ):
        Simulator(governor, fresh).Initialize()


def test_a_nan_target_leaves_the_process_alive():
    """The NaN target through a whole diagram in a process of its own: it
    used to abort inside Drake, which no test in this process could see."""
    script = textwrap.dedent(
        """
        import numpy as np
        from pydrake.systems.analysis import Simulator
        from pydrake.systems.framework import DiagramBuilder
        from pydrake.systems.primitives import ConstantVectorSource
        from drake_deepmpc.experiments.config import load_config
        from drake_deepmpc.models.skid_steer import SkidSteerRobot
        from drake_deepmpc.planning.reference_planner import ReferencePlanner
        from drake_deepmpc.systems.reference_governor import (
            GovernorDiagnostics,
            ReferenceGovernor,
        )

        robot = SkidSteerRobot()
        config = load_config().controller.resolved(robot)
        builder = DiagramBuilder()
        governor = builder.AddSystem(
            ReferenceGovernor(
                robot,
                ReferencePlanner(robot, config),
                config.governor,
                config.mpc.horizon,
            )
        )
        state = builder.AddSystem(ConstantVectorSource(robot.initial_state))
        target = builder.AddSystem(ConstantVectorSource(robot.state_setpoint))
        builder.Connect(state.get_output_port(), governor.GetInputPort("state"))
        builder.Connect(target.get_output_port(), governor.GetInputPort("target"))
        diagram = builder.Build()
        simulator = Simulator(diagram)
        context = simulator.get_mutable_context()
        simulator.Initialize()
        source = target.GetMyMutableContextFromRoot(context)
        target.get_mutable_source_value(source).SetFromVector(np.full(5, np.nan))
        simulator.AdvanceTo(5 * robot.time_step)
        port = governor.GetOutputPort("governor_diagnostics")
        print(GovernorDiagnostics(port.Eval(governor.GetMyContextFromRoot(context))))
        """
    )
    result = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 0, result.stderr
    assert "refusal=1.0, refused_nonfinite=1.0," in result.stdout
    assert "plan_start=0.0" in result.stdout


def test_a_target_outside_x_r_is_refused_without_a_solve(
    robot, governor, paper_plan, monkeypatch
):
    context, target, simulator = _started(governor, robot)
    monkeypatch.setattr(
        governor.planner,
        "plan",
        lambda *args: pytest.fail("a refused target was solved"),
    )
    # A cross-track error of 0.49 m: inside X (0.5) but not X_r (0.45).
    target.GetMutableData().set_value(robot.state_setpoint + [0.0, 0.49, 0, 0, 0])
    simulator.AdvanceTo((DELAY + 3.5) * robot.time_step)
    book = _book(governor, context)
    assert _refusals(book)["outside"] == 1 and sum(_refusals(book).values()) == 1
    assert book.refusal == 1 + REFUSAL_REASONS.index("outside")
    assert book.plan_start == 0 and book.replan_switch == 0
    np.testing.assert_array_equal(governor.get_plan(context).states, paper_plan.states)


def test_a_target_that_is_no_equilibrium_is_refused(robot, governor, paper_plan):
    context, target, simulator = _started(governor, robot)
    # v = −0.7: the robot moves on at 0.1 m/s, so x changes every sample.
    moving = robot.state_setpoint + [0.0, 0.0, 0.0, 0.1, 0.0]
    target.GetMutableData().set_value(moving)
    simulator.AdvanceTo(4.5 * robot.time_step)
    book = _book(governor, context)
    assert _refusals(book)["not_equilibrium"] == 1
    assert book.refusal == 1 + REFUSAL_REASONS.index("not_equilibrium")
    np.testing.assert_array_equal(governor.get_plan(context).states, paper_plan.states)
    # Back to the plan's target: nothing refused now; the same bad target
    # again is a new refusal.
    target.GetMutableData().set_value(robot.state_setpoint)
    simulator.AdvanceTo(5.5 * robot.time_step)
    assert _book(governor, context).refusal == 0
    target.GetMutableData().set_value(moving)
    simulator.AdvanceTo(6.5 * robot.time_step)
    assert _refusals(_book(governor, context))["not_equilibrium"] == 2


@pytest.fixture(scope="module")
def short_governor(robot):
    """N_ref = 40 samples (2 s): x_0 reaches x^s, but 1.8 m backwards does
    not fit (at most 0.55 m/s in reverse, inside X_r)."""
    config = replace(paper_controller(), governor=paper_governor(horizon=40))
    return reference_governor(robot, config)


def test_an_unreachable_target_is_refused_once_and_the_plan_kept(
    robot, short_governor, monkeypatch
):
    governor = short_governor
    solves = []
    real_plan = governor.planner.plan
    monkeypatch.setattr(
        governor.planner, "plan", lambda *args: solves.append(1) or real_plan(*args)
    )
    context, target, simulator = _started(governor, robot)
    far = np.array([-1.8, 0.0, 0.0, -0.8, 0.0])  # in X_r, at rest, held by u = 0
    assert setpoint_problem(robot, paper_controller(), far) is None
    target.GetMutableData().set_value(far)
    switch = 1 + DELAY
    simulator.AdvanceTo((switch + 5.5) * robot.time_step)
    book = _book(governor, context)
    assert _refusals(book)["unreachable"] == 1 and len(solves) == 1
    assert book.refusal == 1 + REFUSAL_REASONS.index("unreachable")
    assert book.plan_start == 0 and book.replan_switch == 0
    np.testing.assert_array_equal(
        governor.get_plan(context).states, governor.default_plan.states
    )


def test_the_warning_names_the_refused_targets_and_why(robot):
    book = GovernorDiagnostics(np.zeros(13))
    assert refused_targets_warning("deep", book, robot.time_step) is None
    book.refused_nonfinite, book.refused_outside = 2, 1
    text = refused_targets_warning("deep", book, robot.time_step)
    assert text.startswith(
        "the reference governor of deep refused 3 targets (2 not finite, 1 "
        "outside X_r); the previous plan was kept each time."
    )
    book.replan_overruns, book.replan_ms_max = 1, 1234.0
    lines = refused_targets_warning("deep", book, robot.time_step).splitlines()
    assert lines[1] == (
        "1 background re-plan of deep's reference governor took longer than "
        "their window (longest 1234 ms): in real time their switch samples waited "
        "for them. "
        "Raise governor.replan_delay (one sample is 50 ms)."
    )


def _loop_with_target(robot, governor, target, governor_config=None):
    """A tube-MPC closed loop whose controller's ``target`` is ``target``'s
    output (its plan from x_0 ``governor``'s, or its own when None)."""
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("plant", ControlAffinePlant(robot))
    config = replace(
        paper_controller(),
        mpc=paper_mpc(solver="daqp"),
        governor=governor_config or paper_governor(),
    )
    controller = builder.AddSystem(
        build_tube_mpc_controller(
            robot,
            config,
            name="tube",
            reference_plan=governor and governor.default_plan,
        )
    )
    target = builder.AddSystem(target)
    builder.Connect(plant.GetOutputPort("state"), controller.get_input_port_state())
    builder.Connect(target.get_output_port(), controller.get_input_port_target())
    builder.Connect(controller.get_output_port_control(), plant.GetInputPort("control"))
    Ts = robot.time_step
    loggers = {
        name: LogVectorOutput(port, builder, Ts)
        for name, port in (
            ("state", plant.GetOutputPort("state")),
            ("governor_diagnostics", controller.GetOutputPort("governor_diagnostics")),
        )
    }
    return ClosedLoop(builder.Build(), plant, controller, loggers, Ts)


def test_simulate_warns_at_the_end_of_a_run_that_refused_targets(robot, governor):
    outside = np.array([0.0, 0.49, 0.0, 0.0, 0.0])  # x^s + this is outside X_r
    loop = _loop_with_target(robot, governor, AlternatingTarget(robot, outside, 2))
    message = "the reference governor of tube refused 1 target (1 outside X_r)"
    with pytest.warns(RefusedTargetWarning, match=re.escape(message)):
        log = simulate(loop, 4)
    refusal = GovernorDiagnostics(log["governor_diagnostics"].T).refusal
    np.testing.assert_array_equal(refusal, [0, 0, 0, 2])  # updated at t = 2
    with warnings.catch_warnings():
        warnings.simplefilter("error", RefusedTargetWarning)
        simulate(loop, 2)  # nothing refused: no warning
    # Refused at initialization: a ValueError naming the cause.
    constant = ConstantVectorSource(robot.state_setpoint + outside)
    loop = _loop_with_target(robot, governor, constant)
    with pytest.raises(
        ValueError, match="target=.* invalid at initialization: it lies outside"
    ):
        simulate(loop, 1)


@pytest.mark.filterwarnings("ignore:.*took longer than their window")
def test_a_replan_process_plans_the_threads_plans_bit_for_bit():
    """From rest at x^s a target change is re-planned by SNOPT (the SQP's
    first QP is infeasible there): in the worker process the plan, and so
    the loop's states, are the thread's to the bit."""
    rest = SkidSteerRobot(initial_state=SkidSteerRobot().state_setpoint)
    offset = NEW_TARGET - rest.state_setpoint
    books, states = {}, {}
    for worker in REPLAN_WORKERS:
        # A change at 6, switched in at 10.
        loop = _loop_with_target(
            rest,
            None,
            AlternatingTarget(rest, offset, 6),
            paper_governor(replan_delay=3, replan_worker=worker),
        )
        log = simulate(loop, 12)
        books[worker] = GovernorDiagnostics(log["governor_diagnostics"].T)
        states[worker] = log.states
    thread, process = books["thread"], books["process"]
    assert set(process.plan_start) == {0, 10} and process.fallback_plans[-1] == 1
    np.testing.assert_array_equal(states["process"], states["thread"])
    for field in ("plan_start", "plan_cost", "fallback_plans", "replan_switch"):
        np.testing.assert_array_equal(getattr(process, field), getattr(thread, field))


@pytest.mark.parametrize(
    "make_model",
    [lambda: PendulumSystemModel(system=PendulumPlant()), live_plant_pendulum],
    ids=["system-model", "multibody-plant-model"],
)
def test_a_model_that_does_not_pickle_cannot_replan_in_a_process(make_model):
    config = packaged_pendulum()[1].controller
    config = replace(config, governor=replace(config.governor, replan_worker="process"))
    with pytest.raises(
        ValueError, match=r"governor\.replan_worker='process' is invalid.*'thread'"
    ):
        reference_governor(make_model(), config)


def test_a_replan_whose_worker_process_dies_is_solved_at_its_switch(
    robot, governor, process_governor
):
    """The worker dies with the re-plan queued: the switch sample plans it
    itself (the same plan), and the next re-plan starts a new worker."""
    in_process = process_governor
    context, target, simulator = _started(in_process, robot)
    worker = REPLAN_WORKER.worker()
    worker.submit(time.sleep, 60)  # the re-plan waits behind it
    Ts = robot.time_step
    plans = []
    # Both re-plans start on the move, where the SQP converges (a fast test).
    targets = (NEW_TARGET, robot.state_setpoint + [0.0, 0.1, 0.0, 0.0, 0.0])
    for change_at, new in zip((7, 15), targets):
        simulator.AdvanceTo((change_at - 0.5) * Ts)
        target.GetMutableData().set_value(new)
        simulator.AdvanceTo((change_at + 0.5) * Ts)  # the request
        if change_at == 7:
            assert worker.pid in worker_pids()
            os.kill(worker.pid, signal.SIGKILL)
        switch = change_at + 1 + PROCESS_DELAY
        simulator.AdvanceTo((switch + 0.5) * Ts)
        assert _book(in_process, context).plan_start == switch
        plans.append(in_process.get_plan(context))
    assert REPLAN_WORKER.worker() is not worker
    assert worker.pid not in worker_pids()  # the soak watches the new one
    for plan, new in zip(plans, targets):
        np.testing.assert_array_equal(
            plan.states, governor.planner.plan(plan.states[0], new).states
        )
    np.testing.assert_array_equal(plans[0].states[0], governor.default_plan.states[11])


def test_a_plan_the_sqp_does_not_converge_on_falls_back_and_is_counted(
    robot, paper_plan
):
    # Two QPs from the straight line are far from a fixed point.
    governor_config = paper_governor(
        solver=dataclasses.replace(GOVERNOR_SQP, iterations=2)
    )
    config = replace(paper_controller(), governor=governor_config)
    governor = reference_governor(robot, config)
    assert governor.default_plan.solver == "snopt"
    assert governor.default_plan.cost == pytest.approx(paper_plan.cost, rel=1e-6)
    context = governor.CreateDefaultContext()
    governor.GetInputPort("state").FixValue(context, robot.initial_state)
    target = governor.GetInputPort("target").FixValue(context, robot.state_setpoint)
    simulator = Simulator(governor, context)
    simulator.Initialize()

    def fallback_plans():
        port = governor.GetOutputPort("governor_diagnostics")
        return GovernorDiagnostics(port.Eval(context)).fallback_plans

    assert fallback_plans() == 1
    target.GetMutableData().set_value(robot.state_setpoint + [0.0, 0.2, 0, 0, 0])
    # A re-plan from rest, by the fallback too, switched in at 1 + DELAY.
    simulator.AdvanceTo((1 + DELAY + 0.5) * robot.time_step)
    assert governor.get_plan(context).states[-1][1] == pytest.approx(
        0.2 + robot.state_setpoint[1]
    )
    assert fallback_plans() == 2


def test_a_given_default_plan_is_used_and_checked(robot, controller_config, governor):
    again = reference_governor(robot, controller_config, governor.default_plan)
    assert again.default_plan is governor.default_plan
    wrong = replace(governor.default_plan, states=governor.default_plan.states[:-1])
    with pytest.raises(ValueError, match="default_plan"):
        reference_governor(robot, controller_config, wrong)


def test_a_closed_loop_runs_with_x_away_from_the_origin():
    model = UprightPendulum()
    config = upright_config("setpoint")
    loop = build_closed_loop(model, build_tube_mpc_controller(model, config))
    log = simulate(loop, 20)
    assert model.state_violation(log.states) == 0.0
    assert np.all(np.abs(log["control"]) <= model.u_max + 1e-9)


def test_an_initial_target_is_checked_as_at_run_time(robot, governor):
    """A ``target`` other than x^s is refused at initialization, naming the
    cause: outside X_r, not an equilibrium, g singular there."""
    for target, cause in [
        (robot.state_setpoint + [0, 0.49, 0, 0, 0], "it lies outside the tightened"),
        (robot.state_setpoint + [0, 0, 0, 0.1, 0], "it is not an equilibrium"),
    ]:
        context = governor.CreateDefaultContext()
        governor.GetInputPort("state").FixValue(context, robot.initial_state)
        governor.GetInputPort("target").FixValue(context, target)
        with pytest.raises(ValueError, match="target=.* at initialization: " + cause):
            Simulator(governor, context).Initialize()
    model = PendulumWithAWeakSpot()
    weak = reference_governor(model, upright_config("box_center"))
    context = weak.CreateDefaultContext()
    weak.GetInputPort("state").FixValue(context, model.initial_state)
    weak.GetInputPort("target").FixValue(context, [np.pi + 0.3, 0.0])
    with pytest.raises(ValueError, match="g\\(x\\^s\\) is singular there"):
        Simulator(weak, context).Initialize()


def test_a_measured_x0_outside_x_is_named_at_initialization(robot, governor):
    loop = build_closed_loop(
        robot,
        build_tube_mpc_controller(
            robot, paper_controller(), reference_plan=governor.default_plan
        ),
    )
    context = loop.diagram.CreateDefaultContext()
    x0 = robot.initial_state.copy()
    x0[1] = 0.8  # y, outside X's [-0.5, 0.5]
    loop.plant.GetMyMutableContextFromRoot(context).SetDiscreteState(x0)
    with pytest.raises(InfeasibleReferenceError) as error:
        Simulator(loop.diagram, context).Initialize()
    message = str(error.value)
    assert "x_0=[-1.0, 0.8," in message and "lies outside X" in message
    assert "x_0[1] (y [m]) = 0.8 not in [-0.5, 0.5]" in message
    assert "Relax" not in message


@pytest.mark.parametrize(
    "build",
    [
        build_tube_mpc_controller,
        build_deep_mpc_controller,
        build_observer_mpc_controller,
    ],
)
def test_an_unconnected_state_input_names_the_controller_at_initialization(
    robot, governor, build
):
    builder = DiagramBuilder()
    builder.AddSystem(
        build(
            robot,
            paper_controller(),
            name="my_controller",
            reference_plan=governor.default_plan,
        )
    )
    diagram = builder.Build()
    diagram.set_name("user_diagram")
    message = (
        r"the input port 'state' of the controller ::user_diagram::my_controller "
        r"is not connected \(the measured x_t; the reference governor reads x_0"
    )
    with pytest.raises(RuntimeError, match=message):
        Simulator(diagram).Initialize()
    # Before any initialization, the first evaluation of the control fails
    # the same way.
    controller = diagram.GetSubsystemByName("my_controller")
    context = diagram.CreateDefaultContext()
    with pytest.raises(RuntimeError, match="::user_diagram::my_controller is not"):
        controller.GetOutputPort("control").Eval(
            controller.GetMyContextFromRoot(context)
        )


def _pendulum_from_urdf_text():
    """The packaged pendulum's model and controller config, the model
    built from the URDF's text (which it pickles as its recipe)."""
    config = packaged_pendulum()[1]
    text = Path(PackageMap().ResolveUrl(config.model.file)).read_text()
    return replace(config.model, file=text).make_model(), config.controller


def test_a_drake_model_replans_in_a_process_to_the_threads_bits():
    """A MultibodyPlantModel from URDF text reaches the worker process,
    which parses the text once: its re-plan is the thread's, to the bit."""
    model, config = _pendulum_from_urdf_text()
    new = model.state_setpoint + [0.1, 0.0]  # held by u^s = m g l sin(0.1)
    switch = 1 + PROCESS_DELAY
    plans = {}
    for worker in REPLAN_WORKERS:
        gov = replace(config.governor, replan_delay=PROCESS_DELAY, replan_worker=worker)
        governor = reference_governor(model, replace(config, governor=gov))
        context, target, simulator = _started(governor, model)
        target.GetMutableData().set_value(new)
        simulator.AdvanceTo((switch + 0.5) * model.time_step)
        assert _book(governor, context).plan_start == switch
        plans[worker] = governor.get_plan(context)
    thread, process = plans["thread"], plans["process"]
    np.testing.assert_allclose(process.states[-1], new, atol=1e-8)
    np.testing.assert_array_equal(process.states, thread.states)
    np.testing.assert_array_equal(process.inputs, thread.inputs)
    assert process.cost == thread.cost
