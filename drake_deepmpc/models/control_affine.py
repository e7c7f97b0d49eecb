"""The control-affine model abstraction of the paper, eq. (1).

    x_{t+1} = f(x_t) + g(x_t) (u_t + h(x_t))

``f`` and ``g`` are known; ``h`` is the unknown matched uncertainty and is used
only by the simulated plant. The controller sees only the nominal dynamics
f̄(x, u) = f(x) + g(x) u.
"""

from __future__ import annotations

import numpy as np

from drake_deepmpc.models.derivatives import (
    autodiff_jacobians,
    checked_trace,
    compiled_linearization,
    dynamics_batch,
    hessians_batch,
    jacobians_batch,
    rollout,
)


class ControlAffineModel:
    """Base class for a discrete-time model x+ = f(x) + g(x) (u + h(x)).

    Subclasses implement :meth:`f`, :meth:`g` and (for a simulated plant only)
    :meth:`h` for one state and call ``super().__init__(...)`` once their own
    parameters are set; the constructor checks the shapes they return. ``f`` and
    ``g`` must accept ``float`` arrays and ``AutoDiffXd`` arrays (write them
    with ``numpy`` functions; ``np.cos`` works on both), because the default
    :meth:`nominal_jacobians` differentiates them with Drake's autodiff.
    Override :meth:`nominal_jacobians` with analytic Jacobians where speed
    matters, and the ``*_batch`` methods with vectorized versions; the exact
    SQP (``mpc.solver`` "sqp") also uses :meth:`nominal_hessians_batch`,
    by default finite differences of the Jacobians.

    Args:
        time_step: Sampling time Ts [s] of the discrete model.
        state_lower: Lower corner of the state box X.
        state_upper: Upper corner of the state box X.
        u_max: The symmetric input bound, U = {u : ||u||_inf <= u_max}:
            give it, or ``input_lower`` and ``input_upper``, not both.
        initial_state: x_0.
        state_setpoint: x^s.
        input_setpoint: u^s; computed as g(x^s)^† (x^s - f(x^s)) if omitted.
        state_names: Optional names of the state coordinates (for plots).
        input_names: Optional names of the input coordinates (for plots).
        actuation_scale: Optional m positive numbers S = diag(actuation_scale)
            mapping u to the actuators' units, τ = S u (ones when omitted).
        input_lower: Optional m numbers: U = {input_lower <= u <= input_upper}
            per component (e.g. a thrust u >= 0), with ``input_upper``; then
            ``u_max`` is omitted and set to ``max_i max(|lower_i|, |upper_i|)``,
            the smallest ||u||_inf bound of that box.
        input_upper: See ``input_lower``.

    Either way the box is exposed as ``input_lower`` and ``input_upper``
    (m-vectors; −u_max and +u_max for ``u_max``), which the controllers and
    the constraint monitor read, and ``u_max`` is the ||u||_inf bound of U.

    Raises:
        ValueError: when a shape is wrong (of an argument, or of f(x), g(x)
            or a defined h(x) at x^s), X is empty, ``u_max`` is not in
            (0, inf) or given with the bounds, only one bound is given, a
            bound is not finite or ``input_lower`` is not below
            ``input_upper``, g(x) is not left-invertible, or (x^s, u^s) is
            not an equilibrium of the nominal dynamics.
    """

    def __init__(
        self,
        *,
        time_step: float,
        state_lower,
        state_upper,
        u_max: float | None = None,
        initial_state,
        state_setpoint,
        input_setpoint=None,
        state_names=None,
        input_names=None,
        actuation_scale=None,
        input_lower=None,
        input_upper=None,
    ):
        self.state_lower = np.asarray(state_lower, dtype=float)
        self.state_upper = np.asarray(state_upper, dtype=float)
        self.num_states = self.state_lower.size
        self.time_step = float(time_step)
        self.initial_state = np.asarray(initial_state, dtype=float)
        self.state_setpoint = np.asarray(state_setpoint, dtype=float)
        _check_arguments(self, time_step, u_max, input_lower, input_upper)
        box = input_box(input_lower, input_upper, self.num_inputs, u_max)
        self.input_lower, self.input_upper = box
        self.u_max = _u_max(u_max, *box)
        self.state_names = _names(state_names, "x", self.num_states)
        self.input_names = _names(input_names, "u", self.num_inputs)
        self.input_setpoint = _checked_input_setpoint(self, input_setpoint)
        self.actuation_scale = checked_actuation_scale(actuation_scale, self.num_inputs)
        self._symbolic = self._trace_derivatives()

    @property
    def derivatives(self) -> str:
        """How f̄'s derivatives are computed: "subclass" (its own
        :meth:`nominal_jacobians`), "symbolic" (compiled from a trace of f
        and g) or "autodiff" (f or g did not trace)."""
        if _overrides(self, "nominal_jacobians"):
            return "subclass"
        return "autodiff" if self._symbolic is None else "symbolic"

    def _trace_derivatives(self):
        """The compiled :class:`SymbolicDerivatives` of f̄, or None: where the
        subclass has its own Jacobians or dynamics, or :func:`checked_trace`
        finds none; a subclass may override it."""
        if _overrides(self, "nominal_jacobians", "nominal_dynamics"):
            return None
        return checked_trace(self)

    def with_own_scratch(self):
        """A model with this one's answers and no evaluation scratch shared
        with it, one per Context of a system that evaluates the model
        (:func:`~drake_deepmpc.systems.context_scratch.declare_model_scratch`),
        so two Contexts evaluate in two threads as serially. Here this model
        itself (f, g and h keep nothing between calls); a subclass that
        evaluates in scratch memory (a Drake Context, a buffer) returns a
        copy with scratch of its own."""
        return self

    # The model, as the subclass defines it.
    def f(self, x):
        """Known drift f(x): an n-vector.

        Args:
            x: The state, an n-vector.
        """
        raise NotImplementedError

    def g(self, x):
        """Known input matrix g(x): an n x m array, left-invertible on X.

        Args:
            x: The state, an n-vector.
        """
        raise NotImplementedError

    def h(self, x):
        """True matched uncertainty h(x) (m-vector); only the simulated plant
        uses it, so a model of a real plant may leave it undefined.

        Args:
            x: The state, an n-vector.

        Raises:
            NotImplementedError: unless a subclass defines it.
        """
        raise NotImplementedError(
            f"{type(self).__name__} does not define h(x), which only a "
            "simulated plant (ControlAffinePlant, true_dynamics) needs"
        )

    # Derived quantities.
    def nominal_dynamics(self, x, u):
        """f̄(x, u) = f(x) + g(x) u, the controller's model: the predicted
        next state, an n-vector.

        Args:
            x: The state x_t, an n-vector.
            u: The input u_t, an m-vector.
        """
        return self.f(x) + self.g(x) @ u

    def true_dynamics(self, x, u, h=None):
        """Eq. (1), the plant's x_{t+1} = f(x) + g(x) (u + h(x)), an n-vector.

        Args:
            x: The state x_t, an n-vector.
            u: The input u_t, an m-vector.
            h: h(x_t), when the caller has it (None: computed here).
        """
        return self.f(x) + self.g(x) @ (u + (self.h(x) if h is None else h))

    def g_pinv(self, x):
        """Left inverse g(x)^† = (g^T g)^{-1} g^T, an m x n array.

        Args:
            x: The state, an n-vector.
        """
        g = np.asarray(self.g(x), dtype=float)
        return np.linalg.solve(g.T @ g, g.T)

    def equilibrium_input(self, x):
        """The u (an m-vector) with f̄(x, u) = x, least squares: g^†(x - f(x)).

        Args:
            x: The state to hold, an n-vector.
        """
        return self.g_pinv(x) @ (np.asarray(x, dtype=float) - self.f(x))

    def nominal_jacobians(self, x, u):
        """(A, B) = (∂f̄/∂x, ∂f̄/∂u) at (x, u), (n, n) and (n, m): compiled
        from the symbolic trace, else by autodiff, unless overridden.

        Args:
            x: The state, an n-vector.
            u: The input, an m-vector.
        """
        if self._symbolic is None:
            return autodiff_jacobians(self.nominal_dynamics, self.num_states, x, u)
        A, B = self.nominal_jacobians_batch(np.atleast_2d(x), np.atleast_2d(u))
        return A[0], B[0]

    def nominal_dynamics_batch(self, X, U):
        """f̄ over the rows of X (K, n) and U (K, m); returns (K, n).

        Args:
            X: States, one per row (K, n).
            U: Inputs, one per row (K, m).
        """
        return dynamics_batch(self._symbolic, self.nominal_dynamics, X, U)

    def nominal_rollout(self, x, inputs):
        """States x_0 = x, x_{i+1} = f̄(x_i, u_i) over the rows of ``inputs``
        (K, m); returns (K+1, n).

        Args:
            x: The initial state x_0, an n-vector.
            inputs: The inputs u_0..u_{K-1}, one per row (K, m).
        """
        return rollout(self._symbolic, self.nominal_dynamics, x, inputs)

    def nominal_jacobians_batch(self, X, U):
        """A (K, n, n) and B (K, n, m) over the rows of X and U: compiled and
        vectorized from the symbolic trace, else row by row.

        Args:
            X: States, one per row (K, n).
            U: Inputs, one per row (K, m).
        """
        return jacobians_batch(self._symbolic, self.nominal_jacobians, X, U)

    def nominal_linearization_batch(self, X, U):
        """(f̄ (K, n), A (K, n, n), B (K, n, m)) over the rows of X and U: what
        the MPC's linearization needs, in one pass where the model can share
        the work (the compiled trace does; override it with the analytic
        models' common subexpressions). A subclass's own batch methods win
        over the compiled trace.

        Args:
            X: States, one per row (K, n).
            U: Inputs, one per row (K, m).
        """
        batches = ("nominal_dynamics_batch", "nominal_jacobians_batch")
        if self._symbolic is not None and not _overrides(self, *batches):
            return compiled_linearization(self._symbolic, X, U)
        return (self.nominal_dynamics_batch(X, U), *self.nominal_jacobians_batch(X, U))

    def nominal_hessians_batch(self, X, U, weights):
        """Weighted second derivatives of f̄ at each row of X, U:
        Σ_k w_k ∇²f̄_k(x, u), the Hessian over z = (x, u), for weights w
        (K, n) (e.g. the dynamics' Lagrange multipliers). Returns
        (K, n+m, n+m), symmetric.

        From the symbolic trace when it differentiates twice (exact);
        otherwise it differentiates :meth:`nominal_jacobians_batch` by central
        differences, all 2(n+m) perturbed knots in one batch call, with steps
        h_j = ε^{1/3}·``max(1, |z_j|)``: truncation and rounding errors are both
        near ε^{2/3} ≈ 4e-11 relative to f̄'s third and first derivatives
        (Drake's autodiff does not nest, so it gives no second derivatives).
        Override it with analytic Hessians where speed or accuracy matters.

        Args:
            X: States, one per row (K, n).
            U: Inputs, one per row (K, m).
            weights: The weights w of each knot's n components of f̄ (K, n).
        """
        jacobians = self.nominal_jacobians_batch
        return hessians_batch(self._symbolic, jacobians, X, U, weights)

    def state_violation(self, x):
        """Largest excursion of x outside X (0 when x is inside).

        Args:
            x: The state, an n-vector.
        """
        x = np.asarray(x, dtype=float)
        excursion = np.maximum(self.state_lower - x, x - self.state_upper)
        return max(float(excursion.max()), 0.0)  # NaN stays NaN

    @property
    def input_half_width(self) -> float:
        """min_i (input_upper_i − input_lower_i) / 2: half the narrowest
        range of U (u_max for the symmetric box). A learning authority u^a_max
        must stay below it, or Ū = [input_lower + u^a_max, input_upper −
        u^a_max] is empty."""
        return float(np.min(self.input_upper - self.input_lower) / 2)

    @property
    def has_h(self) -> bool:
        """Whether the subclass defines :meth:`h`; only the simulated plant
        (:meth:`true_dynamics`) needs it, never the controller."""
        return _overrides(self, "h")

    def to_actuation(self, u):
        """τ = S u: u (an m-vector, or rows of them) in the actuators' units.

        Args:
            u: Inputs in the model's units: an m-vector or rows of them.
        """
        return self.actuation_scale * np.asarray(u, dtype=float)

    def from_actuation(self, tau):
        """u = S⁻¹ τ: actuator commands (an m-vector, or rows) in the model's units.

        Args:
            tau: Actuator commands: an m-vector or rows of them.
        """
        return np.asarray(tau, dtype=float) / self.actuation_scale


def _overrides(model, *names):
    """Whether the class of ``model`` defines any of the methods ``names``
    of :class:`ControlAffineModel` itself."""
    cls = type(model)
    return any(getattr(cls, n) is not getattr(ControlAffineModel, n) for n in names)


def _u_max(u_max, input_lower, input_upper):
    """u_max, or the smallest ||u||_inf bound of the box when it is None."""
    if u_max is not None:
        return float(u_max)
    return float(np.max(np.maximum(-input_lower, input_upper)))


def _names(names, prefix, size):
    """``names`` as a list, or prefix0, prefix1, ... when None."""
    return list(names or [f"{prefix}{i}" for i in range(size)])


def _check_arguments(model, time_step, u_max, input_lower, input_upper):
    """The constructor's checks of Ts, of the way U is given, of X, x_0 and
    x^s (set on ``model``), then of the shapes f, g and h return at x^s
    (which sets ``num_inputs``)."""
    n = model.num_states
    if model.time_step <= 0:
        raise ValueError(
            f"time_step={time_step!r} is invalid for the model "
            f"{type(model).__name__}; allowed: (0, inf) seconds"
        )
    _check_u_max(u_max, input_lower, input_upper)
    _check_shape("state_upper", model.state_upper, (n,))
    _check_shape("initial_state", model.initial_state, (n,))
    _check_shape("state_setpoint", model.state_setpoint, (n,))
    for name in ("state_lower", "state_upper", "initial_state", "state_setpoint"):
        value = getattr(model, name)
        if not np.all(np.isfinite(value)):
            raise ValueError(f"{name}={value} must be finite")
    if np.any(model.state_lower >= model.state_upper):
        raise ValueError(
            f"state box X is empty: state_lower={model.state_lower} must be "
            f"< state_upper={model.state_upper} elementwise"
        )
    for name in ("initial_state", "state_setpoint"):
        x = getattr(model, name)
        if np.any(x < model.state_lower) or np.any(x > model.state_upper):
            raise ValueError(
                f"{name}={x.tolist()} lies outside X; allowed: inside "
                f"[{model.state_lower.tolist()}, {model.state_upper.tolist()}]"
            )
    _check_model_shapes(model)


def _check_model_shapes(model):
    # Broadcasting would hide a wrong length until a solver fails (e.g. an
    # f of length 1 passes the equilibrium check), so check the shapes at
    # x^s once. Sets num_inputs, which g defines.
    n, xs = model.num_states, model.state_setpoint
    g = np.asarray(model.g(xs), dtype=float)
    if g.ndim != 2 or g.shape[0] != n:
        raise ValueError(
            f"g(x) returns shape {g.shape} at x^s; expected ({n}, m), n = "
            f"{n} states by m inputs"
        )
    m = model.num_inputs = g.shape[1]
    f = np.asarray(model.f(xs), dtype=float)
    if f.shape != (n,):
        raise ValueError(f"f(x) returns shape {f.shape} at x^s; expected ({n},)")
    if model.has_h:
        h = np.asarray(model.h(xs), dtype=float)
        if h.shape != (m,):
            raise ValueError(
                f"h(x) returns shape {h.shape} at x^s; expected ({m},), one "
                "entry per input (or leave h undefined: only a simulated "
                "plant needs it)"
            )


def _check_left_invertible(model):
    # g must be left-invertible on all of X (assumption 1-f); check it at
    # the set-point, x_0 and a seeded sample of X.
    rng = np.random.default_rng(0)
    samples = rng.uniform(
        model.state_lower, model.state_upper, size=(32, model.num_states)
    )
    for x in [model.state_setpoint, model.initial_state, *samples]:
        g = np.asarray(model.g(x), dtype=float)
        s = np.linalg.svd(g, compute_uv=False)
        if s[-1] <= 1e-12 * max(s[0], 1.0):
            raise ValueError(
                f"g(x) is not left-invertible at x={x}: singular values {s}"
            )


def _checked_input_setpoint(model, input_setpoint):
    """u^s (g(x^s)^† (x^s - f(x^s)) for None) once g is left-invertible and
    (x^s, u^s) is an equilibrium of f̄, or ValueError."""
    _check_left_invertible(model)
    if input_setpoint is None:
        input_setpoint = model.equilibrium_input(model.state_setpoint)
    input_setpoint = np.asarray(input_setpoint, dtype=float)
    _check_shape("input_setpoint", input_setpoint, (model.num_inputs,))
    residual = model.state_setpoint - model.nominal_dynamics(
        model.state_setpoint, input_setpoint
    )
    if np.max(np.abs(residual)) > 1e-8:
        raise ValueError(
            "(state_setpoint, input_setpoint) is not an equilibrium of the "
            f"nominal dynamics: x^s - f̄(x^s, u^s) = {residual}"
        )
    return input_setpoint


def checked_actuation_scale(actuation_scale, m):
    """S as m finite numbers > 0 (ones for None).

    Args:
        actuation_scale: The m scales, or None.
        m: The number of inputs.

    Raises:
        ValueError: naming ``actuation_scale`` unless it is m finite numbers > 0.
    """
    scale = np.ones(m) if actuation_scale is None else actuation_scale
    checked = np.asarray(scale, dtype=float)
    if checked.shape != (m,) or not np.all(np.isfinite(checked) & (checked > 0)):
        raise ValueError(
            f"actuation_scale={np.asarray(scale).tolist()} is invalid; "
            f"allowed: {m} finite numbers > 0"
        )
    return checked


def _check_u_max(u_max, input_lower, input_upper):
    bounds = input_lower is not None or input_upper is not None
    if u_max is None and not bounds:
        raise ValueError(
            "u_max is required; allowed: a number in (0, inf), or omit it and "
            "give input_lower and input_upper"
        )
    if u_max is not None and bounds:
        raise ValueError(
            f"u_max={u_max} is given with input_lower/input_upper; allowed: one "
            "of the two (u_max is the symmetric box, and is derived from the "
            "bounds when they are given)"
        )
    if u_max is not None and not 0 < float(u_max) < np.inf:
        raise ValueError(f"u_max={u_max} is invalid; allowed: (0, inf)")


def input_box(input_lower, input_upper, num_inputs, u_max=None):
    """(lower, upper): the per-component input box, checked.

    Both None gives [−u_max, u_max] in each of the ``num_inputs``
    components; otherwise both must be ``num_inputs`` finite numbers with
    lower < upper.

    Args:
        input_lower: The lower bounds of U (``num_inputs`` numbers), or None.
        input_upper: The upper bounds of U (``num_inputs`` numbers), or None.
        num_inputs: m, the number of inputs.
        u_max: The half-width of the symmetric box when both bounds are None.

    Raises:
        ValueError: naming ``input_lower`` or ``input_upper`` when only one
            is given, one has the wrong length or is not finite, or a lower
            bound is not below its upper bound.
    """
    if input_lower is None and input_upper is None:
        return np.full(num_inputs, -float(u_max)), np.full(num_inputs, float(u_max))
    box = {"input_lower": input_lower, "input_upper": input_upper}
    for name, value in box.items():
        if value is None:
            other = "input_upper" if name == "input_lower" else "input_lower"
            raise ValueError(
                f"{name} is required with {other}; allowed: both bounds of U, "
                "or neither (the symmetric box of u_max)"
            )
        box[name] = np.asarray(value, dtype=float)
        if box[name].shape != (num_inputs,) or not np.all(np.isfinite(box[name])):
            raise ValueError(
                f"{name}={np.asarray(value).tolist()} is invalid; allowed: "
                f"{num_inputs} finite numbers, one per input"
            )
    lower, upper = box["input_lower"], box["input_upper"]
    if np.any(lower >= upper):
        raise ValueError(
            f"input_lower={lower.tolist()}, input_upper={upper.tolist()} is "
            "invalid: the input box U is empty; allowed: input_lower < "
            "input_upper in every component"
        )
    return lower, upper


def _check_shape(name, value, shape):
    if value.shape != shape:
        raise ValueError(f"{name} has shape {value.shape}; expected {shape}")
