"""A :class:`ControlAffineModel` from any Drake `System`: the controller's
model taken from the system itself instead of written by hand.

The one-step map F(x, u) of the system is

- a discrete system (one periodic update of period Ts): the next state;
- a continuous system: explicit Euler, F(x, u) = x + Ts·ẋ(x, u)
  (:class:`~drake_deepmpc.models.multibody.MultibodyPlantModel` uses the
  semi-implicit variant for x = [q; v]).

Eq. (1) needs F affine in u: f(x) = F(x, 0) and g(x) = ∂F/∂u, checked at
sampled states and inputs. The derivatives (``jacobians=``) come from

- ``"symbolic"``: the system's ``ToSymbolic()`` copy traced once on symbolic
  (x, u), compiled to vectorized numpy (:mod:`drake_deepmpc.models.symbolic`,
  as for a hand-written model): a horizon's Jacobians, and the exact SQP's
  Hessians, in one array pass;
- ``"central_differences"``: the double system, every perturbed point of a
  horizon in one C++ batch call (relative error near ε^{2/3} ≈ 4e-11);
- ``"autodiff"``: the system's ``ToAutoDiffXd()`` copy, exact, one
  evaluation per knot (the slowest; ``make bench`` section 7).

The default (None) is the first of the two fast ones the system allows:
symbolic where it traces and the compiled result matches autodiff at seeded
samples, central differences otherwise; ``model.derivatives`` says which.

A model built from a factory of its system (a module-level function or
class, or a ``functools.partial`` of one) pickles: the pickle holds that
recipe, and unpickling builds the system and the model again, with the same
bits (a worker process does so once). One built from a live `System` does
not pickle.

Either way the model evaluates in Drake Contexts of its own, scratch memory
that every evaluation overwrites: one model must not be evaluated from two
threads at once. :meth:`SystemModel.with_own_scratch` gives a copy with
Contexts of its own, and each Context of a controller's systems evaluates
its own copy.
"""

from __future__ import annotations

import copy
import functools
import re

import numpy as np
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.symbolic import Expression, MakeVectorVariable
from pydrake.systems.framework import System

from drake_deepmpc.models.control_affine import (
    ControlAffineModel,
    checked_actuation_scale,
    input_box,
)
from drake_deepmpc.models.derivatives import (
    central_difference_points,
    compiled_linearization,
)
from drake_deepmpc.models.symbolic import NotTraceableError, SymbolicDerivatives
from drake_deepmpc.models.system_evaluator import SystemEvaluator
from drake_deepmpc.validation import require_one_of

# F(x, u) − F(x, 0) − g(x) u may differ by rounding only: this many ulps of
# the largest term.
_AFFINE_TOLERANCE = 1e-8
#: The values of ``jacobians`` (None: the first of the first two the system allows).
JACOBIANS = ("symbolic", "central_differences", "autodiff")
#: What a model's pickle leaves out: its Drake objects and what is compiled
#: from them, which unpickling builds again from the model's recipe.
_REBUILT = frozenset(
    {"system", "plant", "_double", "_autodiff", "_compiled", "_hessian"}
)


def recipe(arguments, field, context):
    """The arguments of a model's ``__init__`` (its ``locals()`` on entry)
    that rebuild it, or None when they hold a live Drake object: ``field``
    a `System`, or a ``context``.

    Args:
        arguments: The ``locals()`` of the model's ``__init__`` on entry.
        field: The name of the argument that holds the system or its factory.
        context: The model's ``context`` argument (None unless given).
    """
    arguments = {k: v for k, v in arguments.items() if k not in ("self", "__class__")}
    if isinstance(arguments[field], System) or context is not None:
        return None
    return arguments


def built_system(system, field):
    """``system`` if it is a `System`, else what the factory ``system()``
    builds.

    Args:
        system: A `System`, or a function of no arguments that builds one.
        field: The argument's name, for the error.

    Raises:
        ValueError: naming ``field`` when it is neither.
    """
    if isinstance(system, System):
        return system
    built = system() if callable(system) else None
    if not isinstance(built, System):
        raise ValueError(
            f"{field}={system!r} is invalid; allowed: a System, or a function "
            "that builds one"
        )
    return built


def _rebuilt(cls, init, arguments, state):
    """A model of class ``cls`` unpickled: ``state`` (its attributes but the
    Drake ones) and ``init(**arguments)`` run on it, which builds those."""
    model = cls.__new__(cls)
    model.__dict__.update(state)
    init.__init__(model, **arguments)
    return model


class SystemModel(ControlAffineModel):
    """The control-affine model of a Drake `System` (eq. 1 without h).

    Args:
        system: A `System` (double) that supports AutoDiffXd, with a vector
            input and a vector state: continuous, or discrete with one
            periodic update; or a function that builds one (a module-level
            function or class, or a ``functools.partial`` of one with
            arguments that pickle), which makes the model pickle.
        time_step: Ts [s]; required for a continuous system, and must equal
            the update period of a discrete one (None: that period).
        state_lower, state_upper: The state box X.
        u_max: The bound of ||u||∞ in the model's units (see
            ``actuation_scale``); or give ``input_lower`` and
            ``input_upper`` instead.
        initial_state: x_0.
        state_setpoint: x^s.
        input_port: The index of the input u (None: the only input port).
        jacobians: "symbolic", "central_differences" or "autodiff", or None
            for the fastest the system allows (see the module docstring).
        context: A context of ``system`` whose parameters the model uses
            (None: the defaults).
        actuation_scale: S: the system's input is S u (None: ones); per-input
            limits ``|τ_i| ≤ s_i·u_max`` become ||u||∞ ≤ u_max.
        input_lower, input_upper: Per-input bounds τ_lower ≤ τ ≤ τ_upper on
            the system's own input (N, N·m), instead of ``u_max``: the
            model's U is [τ_lower / s_i, τ_upper / s_i] per component.
        input_setpoint, state_names, input_names: As for
            :class:`ControlAffineModel`.

    Raises:
        ValueError: when the system cannot be converted to AutoDiffXd, has no
            or several vector inputs and ``input_port`` is None, has a state
            that is neither one continuous vector nor one discrete group, when
            ``time_step`` is missing or disagrees with the update period, when
            F is not affine in u, for bounds that are not finite with
            ``input_lower`` < ``input_upper``, one per input, or for any
            :class:`ControlAffineModel` check.
    """

    def __init__(
        self,
        system,
        *,
        state_lower,
        state_upper,
        u_max=None,
        initial_state,
        state_setpoint,
        time_step=None,
        input_port=None,
        jacobians=None,
        context=None,
        actuation_scale=None,
        input_setpoint=None,
        state_names=None,
        input_names=None,
        input_lower=None,
        input_upper=None,
    ):
        arguments = recipe(locals(), "system", context)
        self.system = system = built_system(system, "system")
        require_one_of("jacobians", jacobians, (None, *JACOBIANS))
        # The base class's checks evaluate g by autodiff, before the trace.
        self.jacobians = "autodiff"
        continuous, time_step = _state_kind(system, time_step)
        self.continuous = continuous
        port_index = _input_port_index(system, input_port)
        # Checked here, not only by the base class: the input bounds are
        # divided by S before it runs.
        size = system.get_input_port(port_index).size()
        self._scale = checked_actuation_scale(actuation_scale, size)
        if input_lower is not None or input_upper is not None:
            lower, upper = input_box(input_lower, input_upper, self._scale.size)
            input_lower, input_upper = lower / self._scale, upper / self._scale
        context = context.Clone() if context else system.CreateDefaultContext()
        ad_system = _autodiff_copy(system)
        ad_context = ad_system.CreateDefaultContext()
        ad_context.SetTimeStateAndParametersFrom(context)
        self._double = SystemEvaluator(system, context, port_index, continuous, float)
        self._autodiff = SystemEvaluator(
            ad_system, ad_context, port_index, continuous, object
        )
        # The base class's checks call f and g, which need Ts and S already
        # (it sets its own time_step and actuation_scale, equal, afterwards).
        self.time_step = float(time_step)
        super().__init__(
            time_step=time_step,
            state_lower=state_lower,
            state_upper=state_upper,
            u_max=u_max,
            input_lower=input_lower,
            input_upper=input_upper,
            initial_state=initial_state,
            state_setpoint=state_setpoint,
            input_setpoint=input_setpoint,
            actuation_scale=self._scale,
            state_names=state_names,
            input_names=input_names,
        )
        _check_affine(self)
        self._compiled = self._hessian = None
        self.jacobians = self._choose_jacobians(jacobians)
        # A subclass that builds the system itself records its own.
        self._recipe = arguments and (SystemModel, arguments)

    def __reduce__(self):
        # The pickle: the recipe and the Python attributes; the Drake ones
        # are built again from the recipe.
        if self._recipe is None:
            raise TypeError(
                f"a {type(self).__name__} of the live System "
                f"{self.system.get_name()!r} (or with a context) does not pickle; "
                "allowed: one built from a factory of its system (a module-level "
                "function or class), or a MultibodyPlantModel from URDF/SDF text, "
                "a path or a URL"
            )
        init, arguments = self._recipe
        state = {k: v for k, v in self.__dict__.items() if k not in _REBUILT}
        return _rebuilt, (type(self), init, arguments, state)

    def __copy__(self):
        # A shallow copy shares the Drake objects (with_own_scratch then
        # replaces the evaluators), rather than rebuilding them as a pickle.
        model = type(self).__new__(type(self))
        model.__dict__.update(self.__dict__)
        return model

    @property
    def derivatives(self) -> str:
        """How F's derivatives are computed: "symbolic", "central_differences"
        or "autodiff" (see the module docstring)."""
        return self.jacobians

    def _choose_jacobians(self, requested):
        if requested in ("central_differences", "autodiff"):
            return requested
        try:
            self._compiled = self._trace_linearization()
            _check_compiled(self)
        except NotTraceableError as error:
            self._compiled = None
            if requested == "symbolic":
                raise ValueError(
                    f"jacobians='symbolic' is invalid for the "
                    f"{system_text(self.system)}: {error}; allowed: "
                    "'central_differences' or 'autodiff'"
                ) from error
            return "central_differences"
        return "symbolic"

    def _trace_linearization(self):
        """(F, A, B) of rows X, U, compiled from the system's symbolic copy.

        Raises:
            NotTraceableError: when the system has no symbolic copy, its step
                does not evaluate on symbolic variables or does not compile.
        """
        n, m = self.num_states, self.num_inputs
        z = MakeVectorVariable(n + m, "z")
        e = np.array([Expression(v) for v in z])
        try:
            system = self.system.ToSymbolic()
            context = system.CreateDefaultContext()
            context.SetTimeStateAndParametersFrom(self._double.context)
            evaluator = SystemEvaluator(
                system, context, self._double.input_port_index, self.continuous, object
            )
            # numpy's object loops report flags Drake's symbolic arithmetic
            # leaves behind; they say nothing here.
            with np.errstate(all="ignore"):
                rate = evaluator.rate(e[:n], self._scale * e[n:])
                fbar = self.discretize(e[:n], rate)
        except (RuntimeError, TypeError, ValueError) as error:
            raise NotTraceableError(f"its step does not trace ({error})") from error
        compiled = SymbolicDerivatives(fbar, z)
        self._hessian = compiled.hessian
        return functools.partial(compiled_linearization, compiled)

    def with_own_scratch(self):
        """A copy that evaluates in Contexts of its own (the same system and
        parameters, so the same bits): what each Context of a system that
        evaluates the model uses, so two of them can run in two threads."""
        model = copy.copy(self)
        model._double = self._double.clone()
        model._autodiff = self._autodiff.clone()
        return model

    # The one-step map. ``discretize`` acts on the last axis and is linear
    # in (x, rate), so it maps batches of knots and transposed Jacobians too.
    def discretize(self, x, rate):
        """x_{t+1} from x_t and the system's ``rate`` (ẋ or the next state),
        both (..., n).

        Args:
            x: The states x_t (..., n).
            rate: The system's rate at x_t: ẋ (continuous) or x_{t+1} (discrete),
                (..., n).
        """
        if not self.continuous:
            return rate
        return x + self.time_step * rate

    def step(self, x, u):
        """F(x, u).

        Args:
            x: The state x_t, an n-vector.
            u: The input u_t (model units), an m-vector.
        """
        tau = self._scale * np.asarray(u, dtype=float)
        x = np.asarray(x, dtype=float)
        return self.discretize(x, self._double.rate(x, tau))

    def step_and_jacobians(self, x, u):
        """(F(x, u), ∂F/∂x, ∂F/∂u) by the model's ``jacobians``.

        Args:
            x: The state x_t, an n-vector.
            u: The input u_t (model units), an m-vector.
        """
        if self.jacobians == "autodiff":
            return self._step_and_autodiff(x, u)
        F, A, B = self.nominal_linearization_batch(np.atleast_2d(x), np.atleast_2d(u))
        return F[0], A[0], B[0]

    def _step_and_autodiff(self, x, u):
        """(F(x, u), ∂F/∂x, ∂F/∂u), the system's rate by one AutoDiffXd
        evaluation in (x, τ)."""
        n = self.num_states
        x = np.asarray(x, dtype=float)
        tau = self._scale * np.asarray(u, dtype=float)
        z = InitializeAutoDiff(np.concatenate([x, tau])).ravel()
        rate = self._autodiff.rate(z[:n], z[n:])
        value = self.discretize(x, ExtractValue(rate).ravel())
        J = self.discretize(np.eye(n + tau.size, n), ExtractGradient(rate).T).T
        return value, J[:, :n], J[:, n:] * self._scale

    # The ControlAffineModel interface.
    def f(self, x):
        return self.step(x, np.zeros(self._scale.size))

    def g(self, x):
        return self._step_and_autodiff(
            np.asarray(x, dtype=float), np.zeros(self._scale.size)
        )[2]

    def nominal_dynamics(self, x, u):
        return self.step(x, u)

    def nominal_dynamics_batch(self, X, U):
        X, U = np.atleast_2d(X).astype(float), np.atleast_2d(U).astype(float)
        return self.discretize(X, self._double.rates(X, U * self._scale))

    def nominal_rollout(self, x, inputs):
        states = [np.asarray(x, dtype=float)]
        for u in inputs:
            states.append(self.step(states[-1], u))
        return np.array(states)

    def nominal_jacobians(self, x, u):
        _, A, B = self.step_and_jacobians(np.asarray(x, float), np.asarray(u, float))
        return A, B

    def nominal_jacobians_batch(self, X, U):
        X, U = np.atleast_2d(X).astype(float), np.atleast_2d(U).astype(float)
        if self.jacobians != "autodiff":
            return self.nominal_linearization_batch(X, U)[1:]
        n, m = self.num_states, self.num_inputs
        A, B = np.empty((len(X), n, n)), np.empty((len(X), n, m))
        for k, (x, u) in enumerate(zip(X, U)):
            _, A[k], B[k] = self._step_and_autodiff(x, u)
        return A, B

    def nominal_linearization_batch(self, X, U):
        X, U = np.atleast_2d(X).astype(float), np.atleast_2d(U).astype(float)
        if self.jacobians == "symbolic":
            return self._compiled(X, U)
        if self.jacobians == "central_differences":
            return _linearization_by_differences(self, X, U)
        return super().nominal_linearization_batch(X, U)

    def nominal_hessians_batch(self, X, U, weights):
        if self.jacobians == "symbolic" and self._hessian is not None:
            X, U = np.atleast_2d(X).astype(float), np.atleast_2d(U).astype(float)
            return self._hessian(np.hstack([X, U, np.atleast_2d(weights)]))
        return super().nominal_hessians_batch(X, U, weights)


def system_text(system):
    """How an error names ``system``: its class and its name, e.g. "system
    QuadrotorPlant (unnamed)" or "system MultibodyPlant 'arm'".

    Args:
        system: A Drake `System`.
    """
    kind = re.sub(r"_\[.*\]$", "", type(system).__name__)
    name = system.get_name()
    return f"system {kind} {name!r}" if name else f"system {kind} (unnamed)"


def _autodiff_copy(system):
    """``system.ToAutoDiffXd()``, or ValueError naming the system."""
    try:
        return system.ToAutoDiffXd()
    except Exception as error:
        raise ValueError(
            f"{system_text(system)} does not support AutoDiffXd "
            f"(ToAutoDiffXd failed: {error}); the model needs its Jacobians"
        ) from error


def _check_affine(model):
    # Eq. (1) needs F(x, u) = f(x) + g(x) u exactly; a system whose input
    # enters nonlinearly (saturation, u², a motor model) cannot be used.
    rng = np.random.default_rng(0)
    n, m = model.num_states, model.num_inputs
    states = rng.uniform(model.state_lower, model.state_upper, size=(8, n))
    inputs = rng.uniform(model.input_lower, model.input_upper, size=(8, m))
    for x, u in zip(np.vstack([model.state_setpoint, states]), inputs):
        f, g, F = model.f(x), model.g(x), model.step(x, u)
        error = np.max(np.abs(F - f - g @ u))
        scale = max(np.max(np.abs(F)), np.max(np.abs(f)), 1.0)
        if error > _AFFINE_TOLERANCE * scale:
            raise ValueError(
                f"{system_text(model.system)} is not affine in its "
                f"input: at x={x.tolist()}, u={u.tolist()}, "
                f"|F(x, u) − f(x) − g(x) u| = {error:.3g}; eq. (1) needs "
                "x_{t+1} = f(x) + g(x) u"
            )


def _check_compiled(model):
    # The compiled trace must be the system's own step: compare it with
    # the double step and autodiff at seeded samples of X × U.
    rng = np.random.default_rng(0)
    X = rng.uniform(model.state_lower, model.state_upper, (4, model.num_states))
    U = rng.uniform(model.input_lower, model.input_upper, (4, model.num_inputs))
    F, A, B = model._compiled(X, U)
    for k, (x, u) in enumerate(zip(X, U)):
        for actual, wanted in zip((F[k], A[k], B[k]), model._step_and_autodiff(x, u)):
            if not np.allclose(actual, wanted, rtol=1e-9, atol=1e-9):
                raise NotTraceableError(
                    f"its compiled trace differs from the system at x={x.tolist()}"
                )


def _linearization_by_differences(model, X, U):
    """(F, A, B) with the Jacobians by central differences in z = (x, τ),
    steps h_j = ε^{1/3}·``max(1, |z_j|)`` (truncation and rounding errors both
    near ε^{2/3}): the K knots and the 2(n+m) points of each in one batch
    call."""
    n, K = model.num_states, len(X)
    Z = np.hstack([X, U * model._scale])
    d = Z.shape[1]
    steps, points = central_difference_points(Z)
    points = np.concatenate([points, Z])
    rates = model._double.rates(points[:, :n], points[:, n:])
    F = model.discretize(X, rates[2 * d * K :])
    rates = rates[: 2 * d * K].reshape(2, d, K, n)
    # (K, d, n): row j of knot k is ∂rate/∂z_j, which discretize maps.
    J_rate = ((rates[0] - rates[1]) / (2.0 * steps.T[:, :, None])).swapaxes(0, 1)
    J = model.discretize(np.eye(d, n), J_rate).swapaxes(1, 2)
    return F, J[:, :, :n], J[:, :, n:] * model._scale


def _state_kind(system, time_step):
    """(continuous, Ts) of ``system``'s state, or ValueError."""
    context = system.CreateDefaultContext()
    nc = context.num_continuous_states()
    groups = context.num_discrete_state_groups()
    if nc > 0 and groups == 0 and context.num_abstract_states() == 0:
        if time_step is None or not time_step > 0:
            raise ValueError(
                f"time_step={time_step!r} is invalid for the continuous "
                f"{system_text(system)}; allowed: (0, inf) seconds (the Euler step)"
            )
        return True, time_step
    if nc == 0 and groups == 1 and context.num_abstract_states() == 0:
        attribute = system.GetUniquePeriodicDiscreteUpdateAttribute()
        if attribute is None:
            raise ValueError(
                f"{system_text(system)} has discrete state but no unique "
                "periodic update; the model needs x_{t+1} = F(x_t, u_t)"
            )
        period = attribute.period_sec()
        if time_step is not None and abs(time_step - period) > 1e-12:
            raise ValueError(
                f"time_step={time_step!r} is invalid; allowed: None or the "
                f"system's update period {period}"
            )
        return False, period
    raise ValueError(
        f"{system_text(system)} has {nc} continuous states, {groups} "
        f"discrete groups and {context.num_abstract_states()} abstract states; "
        "allowed: one continuous state vector or one discrete group"
    )


def _input_port_index(system, input_port):
    if input_port is not None:
        return int(input_port)
    if system.num_input_ports() != 1:
        raise ValueError(
            f"{system_text(system)} has {system.num_input_ports()} input "
            "ports; give input_port= (the index of u)"
        )
    return 0
