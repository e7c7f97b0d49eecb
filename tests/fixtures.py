"""Helpers the tests share: the paper's config, small models, the
controller's systems built from a whole config, feedthrough and KKT
checks, and networks of a user's own (importable by name)."""

import contextlib
import math

import numpy as np
import pytest
import torch
from pydrake.examples import PendulumPlant
from pydrake.systems.framework import BasicVector, LeafSystem
from torch import nn

from drake_deepmpc.config import (
    ControllerConfig,
    ReferenceGovernorConfig,
    TrackingMpcConfig,
    replace,
)
from drake_deepmpc.experiments.config import load_config
from drake_deepmpc.models import ControlAffineModel
from drake_deepmpc.models.drake_system import SystemModel
from drake_deepmpc.models.multibody import MultibodyPlantModel
from drake_deepmpc.planning.reference_planner import ReferencePlanner
from drake_deepmpc.systems.adaptive_output_layer import AdaptiveOutputLayer
from drake_deepmpc.systems.disturbance_observer import DisturbanceObserver
from drake_deepmpc.systems.feature_trainer import FeatureTrainer
from drake_deepmpc.systems.reference_governor import ReferenceGovernor
from drake_deepmpc.systems.replay_buffer import ReplayBuffer
from drake_deepmpc.systems.tracking_mpc import TrackingMPC

# The paper's controller config (``configs/paper.yaml``) and its sections
# with some fields changed. Most tests were written against the paper's
# values, which the package's defaults (for a robot at its own rate) are not.

_PAPER = load_config().controller


def paper_controller(**changes):
    """The paper's ControllerConfig with ``changes``."""
    return replace(_PAPER, **changes)


def paper_mpc(**changes):
    """The paper's TrackingMpcConfig with ``changes``."""
    return replace(_PAPER.mpc, **changes)


def paper_governor(**changes):
    """The paper's ReferenceGovernorConfig with ``changes``."""
    return replace(_PAPER.governor, **changes)


def paper_learning(**changes):
    """The paper's LearningConfig with ``changes``."""
    return replace(_PAPER.learning, **changes)


# A planar double integrator for the tests: the discrete model (the exact
# zero-order-hold discretization, so a continuous plant at the samples equals
# the discrete one) and the continuous-time plant.


class DoubleIntegrator(ControlAffineModel):
    """State [p_x, p_y, v_x, v_y], input the accelerations; h = 0 unless
    ``disturbance`` is given (a constant matched one)."""

    def __init__(self, time_step=0.1, disturbance=(0.0, 0.0), **kwargs):
        Ts = time_step
        self._g = np.vstack([0.5 * Ts**2 * np.eye(2), Ts * np.eye(2)])
        self._A = np.block([[np.eye(2), Ts * np.eye(2)], [np.zeros((2, 2)), np.eye(2)]])
        self.disturbance = np.asarray(disturbance, dtype=float)
        super().__init__(
            time_step=Ts,
            state_lower=[-2.0, -2.0, -2.0, -2.0],
            state_upper=[2.0, 2.0, 2.0, 2.0],
            u_max=1.0,
            initial_state=[-1.0, 0.5, 0.0, 0.0],
            state_setpoint=[0.0, 0.0, 0.0, 0.0],
            input_setpoint=[0.0, 0.0],
            **kwargs,
        )

    def f(self, x):
        return self._A @ x

    def g(self, x):
        return self._g

    def h(self, x):
        return self.disturbance + 0.0 * x[:2]


def double_integrator_config(**mpc):
    """A tube-MPC config sized for the double integrator."""
    return replace(
        paper_controller(),
        learning_authority=0.0,
        mpc=paper_mpc(
            horizon=10,
            state_weights=[1.0] * 4,
            input_weights=[0.1, 0.1],
            terminal_weights=[10.0] * 4,
            solver="clarabel",
            **mpc,
        ),
    )


class ContinuousDoubleIntegrator(LeafSystem):
    """ṗ = v, v̇ = S⁻¹τ + h, with continuous state; ports as
    :class:`~drake_deepmpc.world.plant.ControlAffinePlant`'s."""

    def __init__(self, model):
        super().__init__()
        self.model = model
        self.DeclareContinuousState(BasicVector(model.initial_state))
        self.DeclareVectorInputPort("control", 2)
        self.DeclareVectorOutputPort(
            "state", 4, self._state, prerequisites_of_calc={self.xc_ticket()}
        )
        self.DeclareVectorOutputPort(
            "disturbance",
            2,
            lambda c, out: out.SetFromVector(self.model.h(self._x(c))),
            prerequisites_of_calc={self.xc_ticket()},
        )

    def _x(self, context):
        return context.get_continuous_state_vector().CopyToVector()

    def DoCalcTimeDerivatives(self, context, derivatives):  # noqa: N802 (Drake)
        x = self._x(context)
        u = self.model.from_actuation(self.get_input_port(0).Eval(context))
        derivatives.get_mutable_vector().SetFromVector(
            np.concatenate([x[2:], u + self.model.h(x)])
        )

    def _state(self, context, output):
        output.SetFromVector(self._x(context))


# Pendulums for the tests: whose models evaluate in Drake Contexts (the
# packaged scenario's MultibodyPlantModel and a SystemModel of Drake's
# PendulumPlant), and one written by hand, balanced upright, whose X excludes
# the origin.


class PendulumSystemModel(SystemModel):
    """Drake's PendulumPlant (1 kg at 0.5 m, damping 0.1 N·m·s), explicit
    Euler at Ts = 0.05 s, raised from 0.6 rad below upright; h is a matched
    disturbance, so ControlAffinePlant simulates it. Built from the class
    PendulumPlant (a factory) it pickles; from an instance it does not."""

    def __init__(self, jacobians="autodiff", system=PendulumPlant):
        super().__init__(
            system,
            time_step=0.05,
            state_lower=[math.pi - 1.5, -6.0],
            state_upper=[math.pi + 1.5, 6.0],
            u_max=5.0,
            initial_state=[math.pi - 0.6, 0.0],
            state_setpoint=[math.pi, 0.0],
            jacobians=jacobians,
        )

    def h(self, x):
        return 0.4 + 0.3 * np.sin(x[:1])


def packaged_pendulum():
    """(model, config, plant) of ``pendulum.yaml``: the MultibodyPlantModel,
    the ExperimentConfig and its continuous MultibodyRobot."""
    config = load_config("pendulum.yaml")
    model = config.model.make_model()
    return model, config, config.model.make_plant(model)


def live_plant_pendulum():
    """The packaged pendulum's MultibodyPlantModel built from its live
    plant, which has no recipe to pickle."""
    model = packaged_pendulum()[0]
    return MultibodyPlantModel(
        model.plant,
        time_step=model.time_step,
        initial_state=model.initial_state,
        state_setpoint=model.state_setpoint,
        state_lower=model.state_lower,
        state_upper=model.state_upper,
        effort_limits=model.effort_limits,
    )


class UprightPendulum(ControlAffineModel):
    """A pendulum balanced upright at θ = π: its X excludes the origin. At
    θ = π + δ it is held by u^s = 2.4525 sin δ (the torque against gravity)."""

    def __init__(self, setpoint_offset=0.0, u_max=3.0):
        super().__init__(
            time_step=0.05,
            state_lower=[np.pi - 0.6, -1.5],
            state_upper=[np.pi + 1.0, 1.5],
            u_max=u_max,
            initial_state=[np.pi - 0.5, 0.0],
            state_setpoint=[np.pi + setpoint_offset, 0.0],
        )

    def f(self, x):
        q, qd = x
        acc = -9.81 / 0.5 * np.sin(q) - 0.1 * qd
        return np.array([q + 0.05 * qd, qd + 0.05 * acc])

    def g(self, x):
        return np.array([[0.0], [0.05 / (0.5 * 0.5**2)]])

    def h(self, x):
        return np.array([-0.2 * x[1]])


def upright_config(center):
    """A controller config for :class:`UprightPendulum`, X_r shrunk about ``center``."""
    return ControllerConfig(
        learning_authority=0.5,
        mpc=TrackingMpcConfig(
            state_weights=[10.0, 0.1], input_weights=[0.1], terminal_weights=[1e3] * 2
        ),
        governor=ReferenceGovernorConfig(horizon=40, tightening_center=center),
    )


class PendulumWithAWeakSpot(UprightPendulum):
    """g vanishes at θ = π + 0.3 (X's random sample for the model's check
    misses that point)."""

    def g(self, x):
        return np.array([[0.0], [0.4 * (x[0] - np.pi - 0.3)]])


# The controller's systems built from a whole ControllerConfig as the
# controllers build them: the config resolved for the model once, then each
# system given its section.


def tracking_mpc(model, config):
    """The TrackingMPC of ``config``."""
    config = config.resolved(model)
    return TrackingMPC(model, config.mpc, config.learning_authority)


def reference_governor(model, config, default_plan=None):
    """The ReferenceGovernor of ``config``."""
    config = config.resolved(model)
    planner = ReferencePlanner(model, config)
    return ReferenceGovernor(
        model, planner, config.governor, config.mpc.horizon, default_plan
    )


def output_layer(model, config, network, initial_parameters):
    """The AdaptiveOutputLayer of ``config``."""
    config = config.resolved(model)
    return AdaptiveOutputLayer(
        model, config.learning, config.learning_authority, network, initial_parameters
    )


def feature_trainer(model, config, network, initial_parameters):
    """The FeatureTrainer of ``config``."""
    config = config.resolved(model)
    return FeatureTrainer(
        model, config.learning, config.learning_authority, network, initial_parameters
    )


def replay_buffer(model, config, network):
    """The ReplayBuffer of ``config``."""
    return ReplayBuffer(model, config.resolved(model).learning, network)


def disturbance_observer(model, config):
    """The DisturbanceObserver of ``config``."""
    config = config.resolved(model)
    return DisturbanceObserver(model, config.observer, config.learning_authority)


# Direct feedthrough of a system, by port names, for the tests.


def feedthroughs(system):
    """The (input, output) port-name pairs with direct feedthrough."""
    return {
        (system.get_input_port(i).get_name(), system.get_output_port(o).get_name())
        for i in range(system.num_input_ports())
        for o in range(system.num_output_ports())
        if system.HasDirectFeedthrough(i, o)
    }


# First-order optimality of an input-box problem, checked from outside the
# solver: at a minimizer u* of J(u) over l <= u <= ū each component of ∇J(u*)
# is zero where u* is inside its bounds, >= 0 at a lower bound and <= 0 at an
# upper one. A solver that solves without the bounds and clips its answer
# into them misses it wherever a bound that binds moves the free inputs.


def push_onto_bounds(input_reference, rng, count=3, by=40.0):
    """The input reference with ``count`` entries moved ``by`` beyond U, so
    that their bounds bind and move the free inputs."""
    ur = np.array(input_reference, dtype=float)
    stages = rng.choice(ur.shape[0], size=count, replace=False)
    ur[stages, rng.integers(0, ur.shape[1], size=count)] += by * rng.choice(
        [-1.0, 1.0], size=count
    )
    return ur


def input_box(mpc, ua):
    """The input box of eqs. (10) and (12), per input of ``mpc``'s horizon."""
    from drake_deepmpc.systems.tracking_mpc import first_input_bounds

    first = first_input_bounds(mpc.model, ua)
    rest = [np.tile(bound, (mpc.horizon - 1, 1)) for bound in mpc.u_bar]
    return tuple(np.vstack([f, r]) for f, r in zip(first, rest))


def linearized_rollout(model, x0, guess, inputs):
    """x_0 = x0, x_{i+1} = f̄(x̄_i, ū_i) + A_i (x_i − x̄_i) + B_i (u_i − ū_i):
    the states of the QP linearized about ``guess`` = (X̄, Ū)."""
    X, U = guess
    F, A, B = model.nominal_linearization_batch(X[:-1], U)
    states = [np.asarray(x0, dtype=float)]
    for i, u in enumerate(inputs):
        states.append(F[i] + A[i] @ (states[-1] - X[i]) + B[i] @ (u - U[i]))
    return np.array(states)


def nonlinear_rollout(model, x0, inputs):
    """x_0 = x0, x_{i+1} = f̄(x_i, u_i): the states of the NLP."""
    states = [np.asarray(x0, dtype=float)]
    for u in inputs:
        states.append(model.nominal_dynamics(states[-1], u))
    return np.array(states)


def tracking_cost(mpc_config, program, states, inputs):
    """Σ_{i<N} ||x_i − x^r_i||²_Q + ||x_N − x^r_N||²_{Q_f} + ||u_i − u^r_i||²_R
    with the weights of ``mpc_config`` (a TrackingMpcConfig, resolved for
    the program's model) and the references ``program`` (any trajectory
    program) was given."""
    weights = mpc_config.resolved(program.model)
    dx = states - program.data.state_reference
    du = inputs - program.data.input_reference
    return float(
        np.sum(dx[:-1] ** 2 @ np.asarray(weights.state_weights))
        + dx[-1] ** 2 @ np.asarray(weights.terminal_weights)
        + np.sum(du**2 @ np.asarray(weights.input_weights))
    )


def gradient(J, inputs, step):
    """∇J by central differences (exact for a quadratic up to rounding)."""
    inputs = np.asarray(inputs, dtype=float)
    flat = inputs.ravel()
    out = np.zeros(flat.size)
    for k in range(flat.size):
        up, down = flat.copy(), flat.copy()
        up[k] += step
        down[k] -= step
        out[k] = (J(up.reshape(inputs.shape)) - J(down.reshape(inputs.shape))) / (
            2 * step
        )
    return out.reshape(inputs.shape)


def assert_kkt(J, inputs, lower, upper, *, step, atol, bound_tol=1e-9):
    """Asserts the first-order conditions of min J over the box [lower,
    upper] (arrays of the inputs' shape) at ``inputs``, with some bound
    active and some input free, and returns ∇J.

    Args:
        atol: the tolerance on ∇J's components (after scaling by
            max(1, ||∇J||_inf), so that it is relative for large costs).
        bound_tol: how close to a bound counts as on it.
    """
    inputs = np.asarray(inputs, dtype=float)
    assert np.all(inputs >= lower - bound_tol) and np.all(inputs <= upper + bound_tol)
    at_lower = inputs <= lower + bound_tol
    at_upper = inputs >= upper - bound_tol
    free = ~(at_lower | at_upper)
    assert (at_lower | at_upper).any(), "no bound is active: the case tests nothing"
    assert free.any(), "every input is on a bound: the case tests no coupling"
    grad = gradient(J, inputs, step)
    scale = max(1.0, float(np.max(np.abs(grad[at_lower | at_upper]), initial=0.0)))
    tol = atol * scale
    np.testing.assert_allclose(grad[free], 0.0, rtol=0, atol=tol)
    assert np.all(grad[at_lower] >= -tol), grad[at_lower]
    assert np.all(grad[at_upper] <= tol), grad[at_upper]
    return grad


# Networks of a user's own, importable (a spawned training worker imports
# them by name).


def elu_network(num_states):
    """Another width, depth and activation than the built-in MLP."""
    return nn.Sequential(
        nn.Linear(num_states, 16), nn.ELU(), nn.Linear(16, 6), nn.Tanh()
    ).double()


class ResidualSoftsign(nn.Module):
    """Another architecture: a residual SiLU block, then softsign features."""

    def __init__(self, num_states, width=10, num_features=5):
        super().__init__()
        self.inner = nn.Linear(num_states, width)
        self.block = nn.Linear(width, width)
        self.outer = nn.Linear(width, num_features)

    def forward(self, x):
        h = nn.functional.silu(self.inner(x))
        h = h + nn.functional.silu(self.block(h))
        return nn.functional.softsign(self.outer(h))


def residual_softsign(num_states):
    return ResidualSoftsign(num_states).double()


class Unbounded(nn.Module):
    """Linear features, not bounded by 1: the layer must clip u^a."""

    def __init__(self, num_states):
        super().__init__()
        self.linear = nn.Linear(num_states, 3).double()
        with torch.no_grad():
            self.linear.weight.copy_(torch.linspace(-1, 1, 3 * num_states).view(3, -1))
            self.linear.bias.fill_(0.5)

    def forward(self, x):
        return 50.0 * self.linear(x)


def float32_network(num_states):
    return nn.Sequential(nn.Linear(num_states, 4), nn.Tanh())


def one_dimensional_output(num_states):
    """Returns one row per batch, flattened: not (B, n_2)."""
    return nn.Sequential(nn.Linear(num_states, 4), nn.Tanh(), nn.Flatten(0)).double()


def relu_times_2(num_states):
    """A ReLU layer, then linear features (no tanh), the weights ×2:
    features beyond ±1 that u^a's bound does not catch while K is small."""
    torch.manual_seed(0)
    network = nn.Sequential(nn.Linear(num_states, 8), nn.ReLU(), nn.Linear(8, 4))
    with torch.no_grad():
        for parameter in network.parameters():
            parameter.mul_(2.0)
    return network.double()


def headless_chromium(chromium, profile):
    """The command line of a headless Chromium on this closed network (the
    machine notes' flags: no background connections, a fresh profile in the
    folder ``profile``), to which a test appends what to render."""
    return [
        chromium,
        "--headless",
        "--no-sandbox",  # as root, as in CI
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        f"--user-data-dir={profile}",
    ]


@contextlib.contextmanager
def local_dask_executor():
    """An executor of a real Dask LocalCluster of two worker processes, one
    thread each (skips the test where ``distributed`` is missing)."""
    distributed = pytest.importorskip("distributed")
    with (
        distributed.LocalCluster(
            n_workers=2,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        yield client.get_executor()
