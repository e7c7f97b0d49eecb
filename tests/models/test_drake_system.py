"""Models from Drake systems: MultibodyPlantModel and SystemModel."""

import pickle
import threading
from pathlib import Path

import numpy as np
import pytest
from pydrake.autodiffutils import AutoDiffXd
from pydrake.examples import PendulumPlant
from pydrake.multibody.parsing import PackageMap, Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.multibody.tree import SpatialInertia
from pydrake.symbolic import Variable
from pydrake.systems.framework import DiagramBuilder, LeafSystem_
from pydrake.systems.primitives import LinearSystem, SymbolicVectorSystem
from pydrake.systems.scalar_conversion import TemplateSystem

from drake_deepmpc.models.drake_system import SystemModel
from drake_deepmpc.models.multibody import MultibodyPlantModel
from tests.fixtures import PendulumSystemModel

PENDULUM = "package://drake/examples/pendulum/Pendulum.urdf"
CART_POLE = "package://drake/examples/multibody/cart_pole/cart_pole.sdf"
ACROBOT = "package://drake/examples/acrobot/Acrobot.urdf"
TS = 0.05


def _plant(url, finalize=True, extra_actuator=None):
    plant = MultibodyPlant(0.0)
    Parser(plant).AddModels(url=url)
    if extra_actuator is not None:
        joint, limit = extra_actuator
        plant.AddJointActuator(f"{joint}_2", plant.GetJointByName(joint), limit)
    if finalize:
        plant.Finalize()
    return plant


def _model(url, **overrides):
    plant = _plant(url)
    n = plant.num_multibody_states()
    kwargs = dict(
        time_step=TS,
        initial_state=np.full(n, 0.1),
        state_setpoint=np.zeros(n),
        state_lower=np.full(n, -4.0),
        state_upper=np.full(n, 4.0),
        effort_limits=np.full(plant.num_actuators(), 10.0),
    )
    return MultibodyPlantModel(plant, **(kwargs | overrides))


def _euler_step(plant, x, tau):
    """The documented semi-implicit Euler step, from the plant's own
    CalcTimeDerivatives."""
    context = plant.CreateDefaultContext()
    context.SetContinuousState(x)
    plant.get_actuation_input_port().FixValue(context, tau)
    xdot = plant.EvalTimeDerivatives(context).CopyToVector()
    nq = plant.num_positions()
    v_next = x[nq:] + TS * xdot[nq:]
    return np.concatenate([x[:nq] + TS * v_next, v_next])


@pytest.mark.parametrize("url", [PENDULUM, CART_POLE, ACROBOT])
def test_model_is_the_plants_euler_step(url):
    model = _model(url)
    rng = np.random.default_rng(3)
    for _ in range(5):
        x = rng.uniform(model.state_lower, model.state_upper)
        u = rng.uniform(-model.u_max, model.u_max, model.num_inputs)
        expected = _euler_step(model.plant, x, model.to_actuation(u))
        np.testing.assert_allclose(model.nominal_dynamics(x, u), expected, atol=1e-9)
        np.testing.assert_allclose(
            model.f(x) + model.g(x) @ u, expected, rtol=0, atol=1e-9
        )


@pytest.mark.parametrize("url", [PENDULUM, CART_POLE, ACROBOT])
def test_jacobians_equal_finite_differences(url):
    model = _model(url)
    assert model.derivatives == "symbolic"
    rng = np.random.default_rng(4)
    X = rng.uniform(model.state_lower, model.state_upper, (4, model.num_states))
    U = rng.uniform(-model.u_max, model.u_max, (4, model.num_inputs))
    A, B = model.nominal_jacobians_batch(X, U)
    h = 1e-6
    for k, (x, u) in enumerate(zip(X, U)):
        A_fd = np.column_stack(
            [
                (model.step(x + h * e, u) - model.step(x - h * e, u)) / (2 * h)
                for e in np.eye(model.num_states)
            ]
        )
        np.testing.assert_allclose(A[k], A_fd, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(B[k], model.g(x), rtol=1e-12, atol=1e-14)


def test_effort_limits_are_scaled_into_one_bound_and_back():
    # An acrobot with a second shoulder actuator of a smaller limit.
    plant = _plant(ACROBOT, extra_actuator=("shoulder", 2.0))
    model = MultibodyPlantModel(
        plant,
        time_step=TS,
        initial_state=[0.1, 0.0, 0.0, 0.0],
        state_setpoint=[0.0, 0.0, 0.0, 0.0],
        state_lower=[-4.0] * 4,
        state_upper=[4.0] * 4,
        effort_limits=[8.0, 2.0],
    )
    assert model.u_max == 8.0
    np.testing.assert_array_equal(model.actuation_scale, [1.0, 0.25])
    u = np.array([8.0, -8.0])  # both actuators at their limits
    np.testing.assert_allclose(model.to_actuation(u), [8.0, -2.0])
    np.testing.assert_allclose(model.from_actuation(model.to_actuation(u)), u)
    x = np.array([0.3, -0.2, 0.5, 1.0])
    np.testing.assert_allclose(
        model.nominal_dynamics(x, u),
        _euler_step(plant, x, model.to_actuation(u)),
        atol=1e-9,
    )


def test_limits_default_to_the_plants_and_must_be_finite():
    plant = _plant(PENDULUM)
    with pytest.raises(ValueError, match="state_lower is required"):
        MultibodyPlantModel(
            plant,
            time_step=TS,
            initial_state=[0.0, 0.0],
            state_setpoint=[0.0, 0.0],
            effort_limits=[1.0],
        )
    with pytest.raises(ValueError, match="plant effort limits"):
        MultibodyPlantModel(
            plant,
            time_step=TS,
            initial_state=[0.0, 0.0],
            state_setpoint=[0.0, 0.0],
            state_lower=[-1.0, -1.0],
            state_upper=[1.0, 1.0],
        )
    with pytest.raises(ValueError, match="effort_limits"):
        _model(PENDULUM, effort_limits=[1.0, 2.0])


def test_plants_the_form_cannot_hold_are_refused():
    with pytest.raises(ValueError, match="Finalize"):
        _model_from(_plant(PENDULUM, finalize=False))
    discrete = MultibodyPlant(0.01)
    Parser(discrete).AddModels(url=PENDULUM)
    discrete.Finalize()
    with pytest.raises(ValueError, match="time_step"):
        _model_from(discrete)
    free = MultibodyPlant(0.0)
    free.AddRigidBody("ball", SpatialInertia.SolidSphereWithMass(1.0, 0.1))
    free.Finalize()
    with pytest.raises(ValueError, match="no actuators"):
        _model_from(free)
    with pytest.raises(ValueError, match="rank"):
        _model_from(_plant(PENDULUM, extra_actuator=("theta", 1.0)))


def test_a_plant_with_a_scene_graph_is_refused_with_the_fix():
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlantSceneGraph(builder, 0.0)
    Parser(plant).AddModels(url=PENDULUM)
    plant.Finalize()
    with pytest.raises(ValueError, match="build the model from a plant of its own"):
        _model_from(plant)


def test_a_quaternion_floating_base_is_refused():
    plant = MultibodyPlant(0.0)
    (pendulum,) = Parser(plant).AddModels(url=PENDULUM)
    plant.AddRigidBody("drone", pendulum, SpatialInertia.SolidSphereWithMass(1.0, 0.1))
    plant.Finalize()
    with pytest.raises(ValueError, match="floating base") as error:
        _model_from(plant)
    # The message says how to weld it, naming the unwelded body.
    assert "plant.WeldFrames(plant.world_frame(), plant.GetFrameByName('drone'))" in (
        str(error.value)
    )
    assert 'type="fixed"' in str(error.value)


def _scalar_model(system, **options):
    """A one-state SystemModel of ``system``: X = [−1, 1], |u| ≤ 1, x_0 =
    x^s = 0 (``options`` as SystemModel's)."""
    return SystemModel(
        system,
        state_lower=[-1.0],
        state_upper=[1.0],
        u_max=1.0,
        initial_state=[0.0],
        state_setpoint=[0.0],
        **options,
    )


@pytest.mark.parametrize("time_step", [-0.05, 0.0, None])
def test_a_bad_time_step_names_the_unnamed_system(time_step):
    system = LinearSystem(-np.eye(1), np.eye(1), np.eye(1), np.zeros((1, 1)))
    with pytest.raises(ValueError, match=r"continuous system LinearSystem \(unnamed\)"):
        _scalar_model(system, time_step=time_step)
    system.set_name("motor")
    with pytest.raises(ValueError, match="continuous system LinearSystem 'motor'"):
        _scalar_model(system, time_step=time_step)


def test_a_negative_time_step_of_a_plant_names_it():
    with pytest.raises(ValueError, match=r"continuous system MultibodyPlant"):
        _model(PENDULUM, time_step=-TS)


def _model_from(plant):
    n = plant.num_multibody_states() if plant.is_finalized() else 2
    return MultibodyPlantModel(
        plant,
        time_step=TS,
        initial_state=np.zeros(n),
        state_setpoint=np.zeros(n),
        state_lower=np.full(n, -1.0),
        state_upper=np.full(n, 1.0),
        effort_limits=np.ones(max(plant.num_actuators(), 1)),
    )


@TemplateSystem.define("python_oscillator_", T_list=(float, AutoDiffXd))
def python_oscillator_(T):
    """q̈ = −q + u in Python: it converts to AutoDiffXd, not to Expression."""

    class Impl(LeafSystem_[T]):
        def _construct(self, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.DeclareVectorInputPort("u", 1)
            self.DeclareContinuousState(1, 1, 0)

        def _construct_copy(self, other, converter=None):
            self._construct(converter=converter)

        def DoCalcTimeDerivatives(self, context, derivatives):  # noqa: N802
            q, v = context.get_continuous_state_vector().CopyToVector()
            u = self.get_input_port(0).Eval(context)[0]
            derivatives.get_mutable_vector().SetFromVector([v, -q + u])

    return Impl


def _linear_model(time_step):
    A = np.array([[1.0, 0.1], [0.0, 0.9]])
    B = np.array([[0.0], [0.2]])
    system = LinearSystem(A, B, np.eye(2), np.zeros((2, 1)), time_step)
    model = SystemModel(
        system,
        time_step=None if time_step else TS,
        state_lower=[-1.0, -1.0],
        state_upper=[1.0, 1.0],
        u_max=1.0,
        initial_state=[0.5, 0.0],
        state_setpoint=[0.0, 0.0],
    )
    return model, A, B


def test_system_model_of_a_discrete_system_is_its_update():
    model, A, B = _linear_model(0.1)
    assert model.time_step == 0.1 and not model.continuous
    x, u = np.array([0.3, -0.2]), np.array([0.7])
    np.testing.assert_allclose(model.nominal_dynamics(x, u), A @ x + B @ u)
    A_model, B_model = model.nominal_jacobians(x, u)
    np.testing.assert_allclose(A_model, A)
    np.testing.assert_allclose(B_model, B)


def test_system_model_of_a_continuous_system_is_explicit_euler():
    model, A, B = _linear_model(0.0)
    x, u = np.array([0.3, -0.2]), np.array([0.7])
    np.testing.assert_allclose(
        model.nominal_dynamics(x, u), x + TS * (A @ x + B @ u), atol=1e-15
    )
    np.testing.assert_allclose(model.g(x), TS * B, atol=1e-15)


def test_system_model_refuses_input_that_is_not_affine():
    x, u = Variable("x"), Variable("u")
    system = SymbolicVectorSystem(
        state=[x], input=[u], dynamics=[-x + u + 0.5 * u * u], time_period=0.0
    )
    with pytest.raises(ValueError, match="not affine"):
        _scalar_model(system, time_step=TS, input_setpoint=[0.0])


def test_system_model_needs_a_time_step_for_a_continuous_system():
    system = LinearSystem(-np.eye(1), np.eye(1), np.eye(1), np.zeros((1, 1)))
    with pytest.raises(ValueError, match="time_step"):
        _scalar_model(system)


def _assert_same_derivatives(exact, compiled, X, U, rng):
    """The compiled linearization equals autodiff's, and the Hessians (exact
    where compiled) autodiff's central differences, at the rows of X, U."""
    W = rng.standard_normal(X.shape)
    for a, b in zip(
        exact.nominal_linearization_batch(X, U),
        compiled.nominal_linearization_batch(X, U),
    ):
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(
        compiled.nominal_hessians_batch(X, U, W),
        exact.nominal_hessians_batch(X, U, W),
        rtol=1e-6,
        atol=1e-7,
    )


@pytest.mark.parametrize("url", [PENDULUM, CART_POLE, ACROBOT])
def test_compiled_derivatives_equal_autodiff(url):
    exact, compiled = _model(url, jacobians="autodiff"), _model(url)
    rng = np.random.default_rng(6)
    X = rng.uniform(exact.state_lower, exact.state_upper, (6, exact.num_states))
    U = rng.uniform(-exact.u_max, exact.u_max, (6, exact.num_inputs))
    _assert_same_derivatives(exact, compiled, X, U, rng)
    x, u = X[0], U[0]
    for a, b in zip(exact.step_and_jacobians(x, u), compiled.step_and_jacobians(x, u)):
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12)


def test_a_system_model_compiles_its_systems_symbolic_copy():
    exact, compiled = PendulumSystemModel("autodiff"), PendulumSystemModel(None)
    assert compiled.derivatives == "symbolic"
    rng = np.random.default_rng(7)
    X = rng.uniform(exact.state_lower, exact.state_upper, (5, 2))
    U = rng.uniform(-exact.u_max, exact.u_max, (5, 1))
    _assert_same_derivatives(exact, compiled, X, U, rng)


def test_a_system_without_a_symbolic_copy_gets_central_differences():
    system = python_oscillator_[None]()
    kwargs = dict(
        time_step=TS,
        state_lower=[-2.0, -4.0],
        state_upper=[2.0, 4.0],
        u_max=3.0,
        initial_state=[0.1, 0.0],
        state_setpoint=[0.0, 0.0],
    )
    assert SystemModel(system, **kwargs).derivatives == "central_differences"
    with pytest.raises(ValueError, match="jacobians='symbolic' is invalid"):
        SystemModel(system, jacobians="symbolic", **kwargs)


@pytest.mark.parametrize("url", [PENDULUM, CART_POLE])
def test_batched_central_differences_equal_autodiff(url):
    exact = _model(url, jacobians="autodiff")
    fast = _model(url, jacobians="central_differences")
    rng = np.random.default_rng(5)
    X = rng.uniform(exact.state_lower, exact.state_upper, (6, exact.num_states))
    U = rng.uniform(-exact.u_max, exact.u_max, (6, exact.num_inputs))
    for a, b in zip(
        exact.nominal_jacobians_batch(X, U), fast.nominal_jacobians_batch(X, U)
    ):
        np.testing.assert_allclose(b, a, rtol=1e-8, atol=1e-9)
    np.testing.assert_array_equal(
        fast.nominal_dynamics_batch(X, U),
        np.array([exact.nominal_dynamics(x, u) for x, u in zip(X, U)]),
    )
    # The linearization evaluates the knots with their perturbed points.
    F, A, B = fast.nominal_linearization_batch(X, U)
    np.testing.assert_array_equal(F, fast.nominal_dynamics_batch(X, U))
    np.testing.assert_array_equal(A, fast.nominal_jacobians_batch(X, U)[0])
    np.testing.assert_array_equal(B, fast.nominal_jacobians_batch(X, U)[1])
    with pytest.raises(ValueError, match="jacobians='exact' is invalid"):
        _model(url, jacobians="exact")


def _evaluations(model, seed, count=40):
    """What the controller's systems ask of a model, at seeded knots."""
    rng = np.random.default_rng(seed)
    n, m = model.num_states, model.num_inputs
    results = []
    for _ in range(count):
        x = rng.uniform(model.state_lower, model.state_upper)
        u = rng.uniform(-model.u_max, model.u_max, m)
        X = rng.uniform(model.state_lower, model.state_upper, (3, n))
        U = rng.uniform(-model.u_max, model.u_max, (3, m))
        results += [model.step(x, u), model.g(x), *model.step_and_jacobians(x, u)]
        results += model.nominal_linearization_batch(X, U)
    return results


@pytest.mark.parametrize(
    "make",
    [
        PendulumSystemModel,
        lambda: _model(PENDULUM),
        lambda: _model(CART_POLE, jacobians="central_differences"),
        lambda: _model(ACROBOT, jacobians="autodiff"),
    ],
    ids=[
        "system",
        "multibody",
        "multibody-central-differences",
        "multibody-autodiff",
    ],
)
def test_copies_with_own_scratch_in_two_threads_give_the_serial_answers(
    make, switch_often
):
    model = make()
    serial = [_evaluations(model, seed) for seed in (1, 2)]
    copies = [model.with_own_scratch() for _ in serial]
    threaded = [None, None]
    barrier = threading.Barrier(2)

    def run(i):
        barrier.wait()
        threaded[i] = _evaluations(copies[i], i + 1)

    threads = [threading.Thread(target=run, args=(i,)) for i in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    for results, expected in zip(threaded, serial):
        assert len(results) == len(expected)
        for value, wanted in zip(results, expected):
            np.testing.assert_array_equal(value, wanted)


def _acrobot_from_urdf_text():
    text = Path(PackageMap().ResolveUrl(ACROBOT)).read_text()
    return MultibodyPlantModel(
        text,
        time_step=TS,
        initial_state=np.full(4, 0.1),
        state_setpoint=np.zeros(4),
        state_lower=np.full(4, -4.0),
        state_upper=np.full(4, 4.0),
        effort_limits=[10.0],
    )


def _arrays(value):
    return value if isinstance(value, tuple) else (value,)


@pytest.mark.parametrize(
    "make_model",
    [
        _acrobot_from_urdf_text,
        lambda: PendulumSystemModel(None),
        lambda: PendulumSystemModel("central_differences"),
    ],
    ids=["multibody-urdf-text", "system-factory", "system-factory-differences"],
)
def test_a_model_from_a_recipe_pickles_to_the_same_bits(make_model):
    """Unpickled (as in a worker process), the model is built again from its
    URDF text or its system's factory: the same dynamics and derivatives,
    to the bit, and copies with their own scratch."""
    model = make_model()
    again = pickle.loads(pickle.dumps(model))
    assert type(again) is type(model) and again.derivatives == model.derivatives
    assert again.system is not model.system
    rng = np.random.default_rng(5)
    X = rng.uniform(model.state_lower, model.state_upper, (6, model.num_states))
    U = rng.uniform(model.input_lower, model.input_upper, (6, model.num_inputs))
    weights = rng.standard_normal((6, model.num_states))
    for copy in (again, again.with_own_scratch()):
        for name, args in (
            ("nominal_dynamics_batch", (X, U)),
            ("nominal_linearization_batch", (X, U)),
            ("nominal_hessians_batch", (X, U, weights)),
            ("f", (X[0],)),
            ("g", (X[0],)),
        ):
            mine, theirs = getattr(model, name)(*args), getattr(copy, name)(*args)
            for a, b in zip(_arrays(mine), _arrays(theirs), strict=True):
                np.testing.assert_array_equal(b, a, err_msg=name)


def test_a_model_of_a_live_system_does_not_pickle():
    for model in (PendulumSystemModel(system=PendulumPlant()), _model(PENDULUM)):
        with pytest.raises(TypeError, match="does not pickle; allowed: one built"):
            pickle.dumps(model)
