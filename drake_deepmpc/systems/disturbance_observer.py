"""A disturbance observer for offset-free MPC: the baseline beside Deep MPC."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.common.containers import namedview

from drake_deepmpc.systems.context_scratch import declare_model_scratch
from drake_deepmpc.systems.sampled_system import SampledSystem
from drake_deepmpc.systems.state_input import eval_state

#: The ``observer_diagnostics`` output port: ``raw_norm`` (||raw ŵ||_inf of
#: this sample, NaN without a previous sample) and ``state_fault`` (x_t was
#: not finite).
ObserverDiagnostics = namedview("ObserverDiagnostics", ["raw_norm", "state_fault"])


@dataclass
class ObserverMemory:
    """What the observer carries from t−1 to t (all of it lives in a Context)."""

    estimate: np.ndarray  # ŵ_{t−1} (zeros at t = 0)
    previous: tuple | None  # (x_{t−1}, u_{t−1}), or None at t = 0 / after a fault


@dataclass
class ObserverStep:
    """One sample of the observer."""

    learning_control: np.ndarray  # u^a_t = clip(−ŵ_t, ±u^a_max)
    estimate: np.ndarray  # ŵ_t
    raw: np.ndarray | None  # g(x_{t−1})^† (x_t − f(x_{t−1})) − u_{t−1}, or None
    state_fault: bool = False  # x_t was not finite: u^a_t = 0, ŵ kept
    # c_t = γ (raw_t − ŵ_{t−1}): how far this sample's update moved the
    # controller's estimate of h at x_{t−1}, beyond following the map's δ_t;
    # None without a previous sample.
    correction: np.ndarray | None = None

    def correction_vector(self, m):
        """c_t, zeros where there is none.

        Args:
            m: The input's dimension (of the zeros).
        """
        return np.zeros(m) if self.correction is None else self.correction

    def diagnostics(self):
        """The ``observer_diagnostics`` vector (an :data:`ObserverDiagnostics`)."""
        raw_norm = np.nan if self.raw is None else np.max(np.abs(self.raw))
        # In ObserverDiagnostics' field order.
        return np.array([raw_norm, self.state_fault], dtype=float)


class DisturbanceObserver(SampledSystem):
    """u^a_t = −ŵ_t, limited to the learning authority, from a filtered
    estimate of the matched disturbance.

    .. pydrake_system::

        name: DisturbanceObserver
        input_ports:
        - state
        - control
        - map_correction (optional)
        output_ports:
        - learning_control
        - disturbance_estimate
        - estimate_correction
        - observer_diagnostics

    Each sample t the matched disturbance of the last step, the quantity
    Algorithm 1 measures, is raw_t = g(x_{t−1})^† (x_t − f(x_{t−1})) −
    u_{t−1} (on eq. (1), h(x_{t−1}) itself), filtered as ŵ_t = (1 − γ)
    ŵ_{t−1} + γ raw_t with the gain γ = ``observer.gain`` (ŵ_{−1} = 0).
    ``learning_control`` is u^a_t = −ŵ_t with each component clipped to
    [−u^a_max, u^a_max], so ||u^a_t||_inf <= u^a_max: the split of eq. (10)
    and the Ū of Deep MPC. Without a previous sample (t = 0, or the sample
    after a fault) ŵ_t = ŵ_{t−1}, so u^a_0 = 0. A non-finite x_t gives
    u^a_t = 0, keeps ŵ and sets state_fault; the next sample starts afresh.

    Beside a learned map (the hybrid), ``control`` is u_t − u^map_t, so
    raw_t is what the map of t−1 missed at x_{t−1}, and ``map_correction``
    is δ_t, by how much the map's update at t moved its estimate of h at
    x_{t−1}. The observer then estimates what the updated map misses:
    ŵ_t = (1 − γ)(ŵ_{t−1} − δ_t) + γ (raw_t − δ_t), so the part of the error
    the map corrected at t is not corrected again (docs/observer.md derives
    it). Unconnected, δ_t = 0.

    ``learning_control`` is direct feedthrough of ``state`` (no extra sample
    of delay); ``control`` (u_t, the total input applied) is only stored for
    the next sample, so it has no feedthrough and closes no algebraic loop.
    ``disturbance_estimate`` is ŵ_t; ``estimate_correction`` is c_t =
    ŵ_t − (ŵ_{t−1} − δ_t) = γ (raw_t − ŵ_{t−1}), how far the update moved the
    controller's estimate of h at x_{t−1} (the observer's ŵ, the hybrid's
    map plus ŵ; zeros without a previous sample), which a state estimator
    with a disturbance state takes out of its own; ``observer_diagnostics``
    is an :data:`ObserverDiagnostics` [raw_norm, state_fault].

    Args:
        model: The :class:`ControlAffineModel` (f, g^†, Ts).
        observer: The ``observer`` section (``gain``).
        learning_authority: u^a_max, the bound of ||u^a||_inf.
    """

    def __init__(self, model, observer, learning_authority):
        super().__init__(model.time_step)
        observer.validate()
        self.model = model
        self._model = declare_model_scratch(self, model)
        self.gain = observer.gain
        self.bound = learning_authority
        n, m = model.num_states, model.num_inputs
        self.declare_memory(
            estimate=m, has_previous=1, previous_state=n, previous_control=m
        )
        self._state_port = self.DeclareVectorInputPort("state", n)
        self._control_port = self.DeclareVectorInputPort("control", m)
        self._correction_port = self.DeclareVectorInputPort("map_correction", m)
        self.declare_step(
            "disturbance observer step", [self._state_port, self._correction_port]
        )
        self.declare_step_output("learning_control", m, lambda s: s.learning_control)
        self.declare_step_output("disturbance_estimate", m, lambda s: s.estimate)
        self.declare_step_output(
            "estimate_correction", m, lambda s: s.correction_vector(m)
        )
        self.declare_step_output(
            "observer_diagnostics",
            len(ObserverDiagnostics.get_fields()),
            ObserverStep.diagnostics,
        )

    def step(
        self, memory: ObserverMemory, x, model=None, map_correction=None
    ) -> ObserverStep:
        """The observer for one sample, as a pure function.

        Args:
            memory: ŵ_{t−1} and (x_{t−1}, u_{t−1}).
            x: x_t.
            model: The model to evaluate (None: :attr:`model`; a Context's
                samples evaluate that Context's own copy).
            map_correction: δ_t, or None (no learned map beside it).
        """
        model = self.model if model is None else model
        m = model.num_inputs
        if not np.all(np.isfinite(x)):
            return ObserverStep(np.zeros(m), memory.estimate, None, state_fault=True)
        raw, estimate, correction = None, memory.estimate, None
        if memory.previous is not None:
            x_prev, u_prev = memory.previous
            raw = model.g_pinv(x_prev) @ (x - model.f(x_prev)) - u_prev
            previous_estimate = memory.estimate
            if map_correction is not None:
                raw = raw - map_correction
                previous_estimate = previous_estimate - map_correction
            estimate = (1 - self.gain) * previous_estimate + self.gain * raw
            correction = estimate - previous_estimate
        ua = np.clip(-estimate, -self.bound, self.bound)
        return ObserverStep(ua, estimate, raw, correction=correction)

    def next_memory(self, step: ObserverStep, x, u) -> ObserverMemory:
        """The memory the next sample starts from, after ``step`` at x_t with
        the applied u_t (fresh after a fault or a non-finite u_t).

        Args:
            step: The sample's :class:`ObserverStep`.
            x: The sample's state x_t.
            u: The input u_t applied at the sample.
        """
        fresh = step.state_fault or not np.all(np.isfinite(u))
        previous = None if fresh else (np.asarray(x, float), np.asarray(u, float))
        return ObserverMemory(step.estimate, previous)

    def calc_step(self, context, memory):
        x = eval_state(self, self._state_port, context)
        correction = None
        if self._correction_port.HasValue(context):
            correction = self._correction_port.Eval(context)
        previous = None
        if memory.has_previous[0]:
            previous = (memory.previous_state, memory.previous_control)
        return self.step(
            ObserverMemory(memory.estimate, previous),
            x,
            self._model(context),
            correction,
        )

    def update_memory(self, context, step, memory):
        x, u = self._state_port.Eval(context), self._control_port.Eval(context)
        previous = self.next_memory(step, x, u).previous
        # A non-finite ŵ would pass through the filter to every later
        # sample; stored as a number, the next samples recover from it.
        memory.estimate = np.nan_to_num(np.asarray(step.estimate, dtype=float))
        memory.has_previous = float(previous is not None)
        n, m = self.model.num_states, self.model.num_inputs
        memory.previous_state, memory.previous_control = previous or (
            np.zeros(n),
            np.zeros(m),
        )
