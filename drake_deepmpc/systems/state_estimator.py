"""An extended Kalman filter on the control-affine model, with the
controller's own estimate of h in its prediction and, optionally, a
disturbance state for what that estimate misses."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.common.containers import namedview

from drake_deepmpc.systems.context_scratch import declare_model_scratch
from drake_deepmpc.systems.sampled_system import SampledSystem
from drake_deepmpc.systems.state_input import eval_state

#: The ``estimator_diagnostics`` output port: ``innovation_norm``
#: (||y_t − x̂_{t|t−1}||_inf, NaN without a prediction), ``measurement_fault``
#: (y_t was not finite: x̂_t is the prediction alone) and ``reset`` (x̂_t = y_t,
#: at t = 0 or after a non-finite prediction or input).
EstimatorDiagnostics = namedview(
    "EstimatorDiagnostics", ["innovation_norm", "measurement_fault", "reset"]
)


@dataclass
class EstimatorMemory:
    """What the filter carries from t−1 to t (all of it lives in a Context):
    ẑ_{t−1|t−1} (x̂, then d̂ if the filter has it), P_{t−1|t−1} and w_{t−1} =
    u_{t−1} + ĥ_{t−1}, or None at t = 0 and after a reset."""

    previous: tuple | None


@dataclass
class EstimatorStep:
    """One sample of the filter."""

    estimate: np.ndarray  # ẑ_{t|t}: x̂_{t|t}, then d̂_{t|t} if the filter has it
    covariance: np.ndarray  # P_{t|t}, of ẑ
    innovation: np.ndarray | None = None  # y_t − x̂_{t|t−1}
    measurement_fault: bool = False
    reset: bool = False

    def diagnostics(self):
        """The ``estimator_diagnostics`` vector (an :data:`EstimatorDiagnostics`)."""
        innovation_norm = (
            np.nan if self.innovation is None else np.max(np.abs(self.innovation))
        )
        # In EstimatorDiagnostics' field order.
        return np.array(
            [innovation_norm, self.measurement_fault, self.reset], dtype=float
        )


class ExtendedKalmanFilter(SampledSystem):
    """x̂_t from the measurement y_t = x_t + v_t, v_t ~ N(0, R), on the model
    x_{t+1} = f(x_t) + g(x_t)(u_t + h(x_t)) + e_t, e_t ~ N(0, Q).

    .. pydrake_system::

        name: ExtendedKalmanFilter
        input_ports:
        - measurement
        - control
        - disturbance_estimate
        - disturbance_correction (optional)
        output_ports:
        - estimated_state
        - estimator_diagnostics
        - disturbance_residual (optional)

    The prediction carries the controller's estimate of h: with w_{t−1} =
    u_{t−1} + ĥ_{t−1} (``control`` the applied u, ``disturbance_estimate``
    ĥ = −u^a: the learned map's K_tᵀφ(x_t), the observer's clipped ŵ_t, 0
    for tube MPC)::

        x̂_{t|t−1} = f(x̂_{t−1}) + g(x̂_{t−1}) w_{t−1},
        A = ∂/∂x [f(x) + g(x) w_{t−1}] at x̂_{t−1} (``model.nominal_jacobians``),
        P_{t|t−1} = A P_{t−1} Aᵀ + Q,
        K = P_{t|t−1} (P_{t|t−1} + R)⁻¹,
        x̂_t = x̂_{t|t−1} + K (y_t − x̂_{t|t−1}),
        P_t = (I − K) P_{t|t−1} (I − K)ᵀ + K R Kᵀ (Joseph's form).

    R = diag(σ_y²) and Q = diag(σ_x²), σ_y = ``estimator.measurement_std``
    and σ_x = ``estimator.process_std``. At t = 0 the filter starts at x̂_0 =
    y_0, P_0 = R.

    With ``estimator.kind`` "ekf_disturbance" the state is z = (x, d), d the
    part of h that ĥ misses, in input units, a random walk d_{t+1} = d_t +
    w_d, w_d ~ N(0, diag(σ_d²)), σ_d = ``estimator.disturbance_std``: the
    prediction is x̂_{t|t−1} = f(x̂_{t−1}) + g(x̂_{t−1})(w_{t−1} + d̂_{t−1}),
    d̂_{t|t−1} = d̂_{t−1}, with A = [[∂/∂x, g(x̂_{t−1})], [0, I]] and Q =
    diag(σ_x², σ_d²); y_t measures x alone, and z_0 = (y_0, 0), P_0 =
    diag(R, σ_d²). A constant error of ĥ then leaves no steady lag of x̂.
    ``disturbance_residual`` (only with it) is d̂_t.

    d̂_t is what ĥ_{t−1} missed at x_{t−1}. A controller that learns moves
    its estimate there in the same sample, by c_t = ĥ_t(x_{t−1}) − ĥ_{t−1}
    (``disturbance_correction``: the map's δ_t, the observer's move of ŵ);
    what ĥ_t misses there is then d̂_t − c_t, and that is what the next
    prediction carries, so an error the controller has corrected is not
    corrected again by d̂ (as for the hybrid's observer, docs/observer.md).
    Unconnected, and without the disturbance state, c_t = 0.

    A non-finite y_t leaves the prediction (x̂_t = x̂_{t|t−1}, P_t =
    P_{t|t−1}) and sets measurement_fault; a non-finite
    prediction, or a non-finite u_t or ĥ_t stored for the next sample,
    restarts the filter from the next measurement (reset).

    ``estimated_state`` and ``estimator_diagnostics`` (an
    :data:`EstimatorDiagnostics`) are direct feedthrough of ``measurement``:
    x̂_t is ready in the sample of y_t. ``control``,
    ``disturbance_estimate`` and ``disturbance_correction`` are only stored
    for the next sample's prediction, so they close no algebraic loop
    through the controller.

    Args:
        model: The :class:`ControlAffineModel` (f, g, their Jacobians, Ts).
        estimator: The ``estimator`` section (σ_y, σ_x, and σ_d with a
            disturbance state).
    """

    def __init__(self, model, estimator):
        super().__init__(model.time_step)
        estimator.validate(model)
        self.model = model
        self._model = declare_model_scratch(self, model)
        self.R = np.diag(np.square(estimator.measurement_std))
        n, m = model.num_states, model.num_inputs
        # d's size: m with the disturbance state, else 0 (then z = x and
        # every step is the plain filter's).
        self._d = m if estimator.kind == "ekf_disturbance" else 0
        d_variance = np.square(estimator.disturbance_std[: self._d])
        self.Q = np.diag(np.concatenate([np.square(estimator.process_std), d_variance]))
        self._P0 = np.diag(np.concatenate([np.diag(self.R), d_variance]))
        size = n + self._d
        self.declare_memory(
            has_previous=1, estimate=size, covariance=size * size, previous_input=m
        )
        self._measurement = self.DeclareVectorInputPort("measurement", n)
        self._control = self.DeclareVectorInputPort("control", m)
        self._disturbance = self.DeclareVectorInputPort("disturbance_estimate", m)
        self._correction = self.DeclareVectorInputPort("disturbance_correction", m)
        self.declare_step("extended Kalman filter step", [self._measurement])
        self.declare_step_output("estimated_state", n, lambda s: s.estimate[:n])
        self.declare_step_output(
            "estimator_diagnostics",
            len(EstimatorDiagnostics.get_fields()),
            EstimatorStep.diagnostics,
        )
        if self._d:
            self.declare_step_output(
                "disturbance_residual", m, lambda s: s.estimate[n:]
            )

    def step(self, memory: EstimatorMemory, y, model=None) -> EstimatorStep:
        """The filter for one sample, as a pure function.

        Args:
            memory: (ẑ_{t−1}, P_{t−1}, w_{t−1}), or None.
            y: y_t.
            model: The model to evaluate (None: :attr:`model`; a Context's
                samples evaluate that Context's own copy).
        """
        model = self.model if model is None else model
        y = np.asarray(y, dtype=float)
        finite = bool(np.all(np.isfinite(y)))
        if memory.previous is None:
            return self._start(y, finite)
        z, P, w = memory.previous
        n = y.size
        x, d = z[:n], z[n:]
        if self._d:
            w = w + d
        z_pred = np.concatenate([model.f(x) + model.g(x) @ w, d])
        A, B = model.nominal_jacobians(x, w)
        if self._d:
            A = np.block([[A, B], [np.zeros((self._d, n)), np.eye(self._d)]])
        P_pred = A @ P @ A.T + self.Q
        if not (np.all(np.isfinite(z_pred)) and np.all(np.isfinite(P_pred))):
            return self._start(y, finite)
        if not finite:
            return EstimatorStep(z_pred, P_pred, None, measurement_fault=True)
        # K = P⁻Hᵀ S⁻¹ with H = [I 0], S = H P⁻ Hᵀ + R; both P⁻ and S are
        # symmetric, so K = (S⁻¹ H P⁻)ᵀ.
        gain = np.linalg.solve(P_pred[:n, :n] + self.R, P_pred[:n]).T
        innovation = y - z_pred[:n]
        keep = np.eye(z.size)
        keep[:, :n] -= gain  # I − K H
        P_new = keep @ P_pred @ keep.T + gain @ self.R @ gain.T
        return EstimatorStep(z_pred + gain @ innovation, P_new, innovation)

    def _start(self, y, finite):
        """z_0 = (y_0, 0), P_0 = diag(R, σ_d²): the filter's (re)start."""
        z = np.concatenate([y, np.zeros(self._d)])
        return EstimatorStep(z, self._P0.copy(), None, not finite, True)

    def next_memory(
        self, step: EstimatorStep, u, disturbance, correction=None
    ) -> EstimatorMemory:
        """The memory the next sample starts from, after ``step`` with the
        applied u_t and ĥ_t (None: restart, if any of them is not finite).

        Args:
            step: The sample's :class:`EstimatorStep`.
            u: The input u_t applied at the sample (``control``).
            disturbance: ĥ_t, the ``disturbance_estimate`` at the sample.
            correction: c_t, how far the controller moved its estimate of h
                at x_{t−1} in this sample (``disturbance_correction``),
                taken out of d̂_t; None (or no disturbance state): none.
        """
        w = np.asarray(u, dtype=float) + np.asarray(disturbance, dtype=float)
        estimate = step.estimate
        if self._d and correction is not None:
            n = estimate.size - self._d
            shift = np.concatenate([np.zeros(n), np.asarray(correction, float)])
            estimate = estimate - shift
        parts = (estimate, step.covariance, w)
        if not all(np.all(np.isfinite(p)) for p in parts):
            return EstimatorMemory(None)
        return EstimatorMemory(tuple(np.array(p, dtype=float) for p in parts))

    def calc_step(self, context, memory):
        y = eval_state(self, self._measurement, context)
        previous = None
        if memory.has_previous[0]:
            size = self.model.num_states + self._d
            previous = (
                memory.estimate,
                memory.covariance.reshape(size, size),
                memory.previous_input,
            )
        return self.step(EstimatorMemory(previous), y, self._model(context))

    def update_memory(self, context, step, memory):
        correction = None
        if self._correction.HasValue(context):
            correction = self._correction.Eval(context)
        previous = self.next_memory(
            step,
            self._control.Eval(context),
            self._disturbance.Eval(context),
            correction,
        ).previous
        size, m = self.model.num_states + self._d, self.model.num_inputs
        x, P, w = previous or (np.zeros(size), np.zeros((size, size)), np.zeros(m))
        memory.has_previous = float(previous is not None)
        memory.estimate, memory.covariance, memory.previous_input = x, P.ravel(), w
