"""Bad input is refused before anything runs; faults at run time are survived,
counted and never reach the plant; learned networks persist."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drake_deepmpc.__main__ import main
from drake_deepmpc.checkpoint import load_network, save_network
from drake_deepmpc.closed_loop import build_closed_loop, simulate
from drake_deepmpc.config import (
    replace,
)
from drake_deepmpc.controllers import build_deep_mpc_controller
from drake_deepmpc.learning.adaptation import learning_control_bound
from drake_deepmpc.models import SkidSteerRobot
from drake_deepmpc.planning import InfeasibleReferenceError, tightened_sets
from drake_deepmpc.systems.adaptive_output_layer import LearningDiagnostics
from drake_deepmpc.systems.feature_trainer import TrainingDiagnostics
from drake_deepmpc.systems.tracking_mpc import SOLVER_RAISED, MpcDiagnostics
from drake_deepmpc.world.faulty_sensor import FaultySensor
from drake_deepmpc.world.plant import ControlAffinePlant
from tests.fixtures import paper_controller, paper_governor, paper_learning, paper_mpc

#: (CLI arguments or YAML text, the field the one-line message must name).
BAD_INPUTS = [
    (["--ua-max", "12"], "learning_authority"),
    (["--ua-max", "-0.5"], "learning_authority"),
    (["--ua-max", "lots"], "--ua-max"),
    (["--steps", "0"], "steps"),
    (["--solver", "cplex"], "--solver"),
    ("controller: {mpc: {horizon: 0}}", "mpc.horizon"),
    ("model: {time_step: 0.0}", "model.time_step"),
    ("controller: {learning: {buffer_capacity: 0}}", "learning.buffer_capacity"),
    ("controller: {learning: {training_period: 0}}", "learning.training_period"),
    ("controller: {mpc: {state_weights: [0.5, 2, -1, 0.5, 5]}}", "mpc.state_weights"),
    ("controller: {mpc: {input_weights: [1, 0]}}", "mpc.input_weights"),
    ("controller: {mpc: {terminal_weights: [1, 1, 1, 1, -1]}}", "mpc.terminal_weights"),
    ("controller: {mpc: {state_weights: [1, 1, 1]}}", "mpc.state_weights"),
    ("model: {initial_state: [0, 0, 0]}", "model.initial_state"),
    ("controller: {governor: {tightening: 1.5}}", "governor.tightening"),
    ("controller: {governor: {tightening: 0.0}}", "governor.tightening"),
    ("model: {initial_state: [-1.0, 0.7, 0.0, 0.0, 0.0]}", "initial_state"),
    ("controller: {governor: {tightening: 0.5}}", "state_setpoint"),
    ("controller: {learning: {adaptation_rate: 1.0}}", "learning.adaptation_rate"),
    ("controller: {learning: {transfer_delay: 0}}", "learning.transfer_delay"),
    ("controller: {governor: {solver: osqp}}", "governor.solver"),
    ("controller: {governor: {replan_worker: gpu}}", "governor.replan_worker"),
    ("controller: {governor: {horizon: 3}}", "governor.tightening"),
    ("stepz: 3", "stepz"),
    ("mpc_failure_warning: 1.5", "mpc_failure_warning"),
    ("steps: [1, 2", "config file"),
    ("model: {mass: -15.0}", "model.mass"),
]


@pytest.mark.parametrize("bad, field", BAD_INPUTS, ids=[f for _, f in BAD_INPUTS])
def test_bad_input_exits_with_one_line_naming_the_field(bad, field, tmp_path, capsys):
    args = ["run", "--quiet", "--out", str(tmp_path)]
    if isinstance(bad, str):
        config = tmp_path / "config.yaml"
        config.write_text(bad + "\n")
        args.insert(1, str(config))
    else:
        args += bad
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("error: ") and field in err[0], err[0]
    assert not (tmp_path / "metrics.json").exists()


class PerturbedRobot(SkidSteerRobot):
    """The paper's robot whose true uncertainty is scale·h + offset."""

    def __init__(self, scale, offset, **kwargs):
        self.scale, self.offset = scale, np.asarray(offset, dtype=float)
        super().__init__(**kwargs)

    def h(self, x):
        return self.scale * super().h(x) + self.offset


def _real_time(ua_max, seed):
    return replace(
        paper_controller(),
        learning_authority=ua_max,
        mpc=paper_mpc(solver="clarabel"),
        governor=paper_governor(horizon=80),
        learning=paper_learning(training_period=10, sgd_iterations=20, seed=seed),
    )


SCENARIOS = {"run": 0, "refused": 0, "steps": 0, "mpc_failures": 0}


@settings(
    max_examples=150,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(
    # x_0 in the central half of X_r (from its edges eq. 8 is mostly
    # infeasible, which the governor refuses before any simulation).
    start=st.lists(st.floats(0.25, 0.75), min_size=5, max_size=5),
    ua_fraction=st.floats(0.0, 0.8, exclude_max=True),
    scale=st.floats(0.0, 2.0),
    offset=st.lists(st.floats(-1.0, 1.0), min_size=2, max_size=2),
    seed=st.integers(0, 2**16),
)
def _random_scenario(start, ua_fraction, scale, offset, seed):
    nominal = SkidSteerRobot()
    ua_max = ua_fraction * nominal.u_max
    config = _real_time(ua_max, seed)
    lo, hi, _ = tightened_sets(nominal, config)
    x0 = lo + np.array(start) * (hi - lo)
    controller_model = SkidSteerRobot(initial_state=x0)
    plant_model = PerturbedRobot(scale, offset, initial_state=x0)
    try:
        controller = build_deep_mpc_controller(controller_model, config)
    except InfeasibleReferenceError:
        SCENARIOS["refused"] += 1  # a clear error before the simulation: fine
        return
    loop = build_closed_loop(
        controller_model, controller, plant=ControlAffinePlant(plant_model)
    )
    log = simulate(loop, 25)
    u, ua = log["control"], log["learning_control"]
    assert np.all(np.isfinite(u)) and np.all(np.isfinite(ua))
    assert np.max(np.abs(u)) <= nominal.u_max + 1e-9
    assert np.max(np.abs(ua)) <= learning_control_bound(ua_max, 2, 4) + 1e-9
    mpc = MpcDiagnostics(log["mpc_diagnostics"].T)
    failures = mpc.solved == 0
    # A sample counts as failed exactly when the solver's status says so, and
    # the running count adds them up.
    np.testing.assert_array_equal(failures, mpc.status != 0)
    np.testing.assert_array_equal(mpc.failures, np.cumsum(failures))
    SCENARIOS["run"] += 1
    SCENARIOS["steps"] += u.shape[0]
    SCENARIOS["mpc_failures"] += int(np.sum(failures))


def test_inputs_stay_bounded_and_finite_in_random_scenarios():
    """Every step of every scenario has a finite u inside U and u^a inside the
    projection's bound; at least 100 scenarios really simulate."""
    _random_scenario()
    total = SCENARIOS["run"] + SCENARIOS["refused"]
    print(f"random scenarios: {SCENARIOS}")
    assert total >= 100
    assert SCENARIOS["run"] >= 100


def test_injected_faults_are_survived_and_reported(robot):
    config = _real_time(3.0, 0)
    controller = build_deep_mpc_controller(robot, config)
    # ... the trainer emits NaN ...
    trainer = controller.trainer()
    trainer.train = lambda params, *args: np.full_like(params, np.nan)
    # ... and the measured state is NaN at samples 8 and 9.
    loop = build_closed_loop(
        robot, controller, sensor=FaultySensor(robot, steps=(8, 9))
    )
    context = loop.diagram.CreateDefaultContext()
    # The solver raises at samples 3, 4 and 17 of this context's program ...
    mpc = controller.mpc()
    program = mpc.get_program(mpc.GetMyContextFromRoot(context))
    real_solve = program.solve

    def failing_solve(*args, **kwargs):
        if round(context.get_time() / robot.time_step) in (3, 4, 17):
            raise RuntimeError("injected solver failure")
        return real_solve(*args, **kwargs)

    program.solve = failing_solve
    data = simulate(loop, 35, context)  # T_1 = 10, T_2 = 20, T_3 = 30
    u = data["control"]
    assert u.shape == (35, 2)
    assert np.all(np.isfinite(u)) and np.max(np.abs(u)) <= robot.u_max
    mpc_diagnostics = MpcDiagnostics(data["mpc_diagnostics"].T)
    # 3, 4 and 17 failed; 8 and 9 had no state to solve from.
    np.testing.assert_array_equal(
        np.flatnonzero(mpc_diagnostics.solved == 0), [3, 4, 8, 9, 17]
    )
    np.testing.assert_array_equal(
        mpc_diagnostics.status[[3, 4, 17]], float(SOLVER_RAISED)
    )
    assert mpc_diagnostics.failures[-1] == 5
    learning = LearningDiagnostics(data["learning_diagnostics"].T)
    np.testing.assert_array_equal(np.flatnonzero(learning.state_fault), [8, 9])
    # NaN features never reached the loop.
    np.testing.assert_array_equal(learning.feature_version, 0)
    training = TrainingDiagnostics(data["training_diagnostics"][-1])
    assert (training.released, training.rejected) == (0, 3)
    assert np.all(np.isfinite(data.states[-1]))


@pytest.fixture(scope="module")
def learned(robot, tmp_path_factory):
    config = _real_time(3.0, 0)
    loop = build_closed_loop(robot, build_deep_mpc_controller(robot, config))
    log = simulate(loop, 25)
    path = tmp_path_factory.mktemp("net") / "network.npz"
    save_network(path, loop.controller, log.context)
    return loop, log, path


def test_a_run_starts_from_a_saved_network(learned):
    loop, log, path = learned
    context = loop.diagram.CreateDefaultContext()
    load_network(path, loop.controller, context)
    layer = loop.controller.layer()
    memory = layer.learning_memory(layer.GetMyContextFromRoot(context))
    saved = layer.learning_memory(layer.GetMyContextFromRoot(log.context))
    np.testing.assert_allclose(memory.K, saved.K, rtol=1e-12)  # already within W̄
    np.testing.assert_array_equal(memory.params, saved.params)
    assert memory.feature_version == saved.feature_version == 2
    buffer = loop.controller.buffer()
    np.testing.assert_array_equal(
        buffer.contents(buffer.GetMyContextFromRoot(context)).states,
        buffer.contents(buffer.GetMyContextFromRoot(log.context)).states,
    )
    again = simulate(loop, 25, context)
    # The learned K acts from the first sample: u^a_0 is already far from zero.
    assert np.linalg.norm(again["learning_control"][0]) > 0.5
    np.testing.assert_array_equal(log["learning_control"][0], 0.0)


def test_a_network_loaded_under_less_authority_is_projected(learned, robot):
    _, _, path = learned
    smaller = build_deep_mpc_controller(robot, _real_time(1.0, 0))
    context = smaller.CreateDefaultContext()
    load_network(path, smaller, context)
    layer = smaller.layer()
    K = layer.learning_memory(layer.GetMyContextFromRoot(context)).K
    assert np.all(np.linalg.norm(K, axis=0) <= layer.bound * (1 + 1e-12))


def test_bad_network_files_are_clear_errors(learned, robot, tmp_path):
    loop, _, path = learned
    context = loop.diagram.CreateDefaultContext()
    with pytest.raises(ValueError, match="does not exist"):
        load_network(tmp_path / "missing.npz", loop.controller, context)
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(path.read_bytes()[:300])
    with pytest.raises(ValueError, match="truncated"):
        load_network(truncated, loop.controller, context)
    other = replace(
        _real_time(3.0, 0),
        learning=paper_learning(hidden_sizes=[8, 6], training_period=10),
    )
    small = build_deep_mpc_controller(robot, other)
    with pytest.raises(ValueError, match=r"saved from the network .*\[8, 12, 4\]"):
        load_network(path, small, small.CreateDefaultContext())
