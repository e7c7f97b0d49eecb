"""The network in the main loop: features φ_j and the adapted output layer K_t
(Algorithm 4)."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from drake_deepmpc.learning.adaptation import (
    project_columns,
    projection_bound,
    update_output_layer,
)

#: Layout of the ``learning_diagnostics`` output port (then ũ_{t−1}, m values).
LEARNING_DIAGNOSTICS = (
    "projection_active",
    "compute_time_ms",
    "feature_version",
    "state_fault",
)


@dataclass
class LearningStep:
    """One sample of the adaptive output layer."""

    learning_control: np.ndarray  # u^a_t = −K_tᵀ φ_j(x_t)
    K: np.ndarray  # K_t, (n_2+1, m)
    theta: np.ndarray  # hidden-layer parameters of φ_j
    feature_version: int  # j
    phi: np.ndarray  # φ_j(x_t)
    projection_active: bool  # eq. (15) scaled a column of K̄_t
    apparent_disturbance: np.ndarray  # ũ_{t−1} (zeros at t = 0)
    compute_time: float  # [s]
    state_fault: bool = False  # x_t was not finite: u^a_t = 0, K kept

    def diagnostics(self):
        """The ``learning_diagnostics`` vector."""
        return np.concatenate(
            [
                [
                    float(self.projection_active),
                    1e3 * self.compute_time,
                    float(self.feature_version),
                    float(self.state_fault),
                ],
                self.apparent_disturbance,
            ]
        )


@dataclass
class LearningMemory:
    """What Algorithm 4 carries from t−1 to t (all of it lives in a Context)."""

    K: np.ndarray
    theta: np.ndarray
    feature_version: int
    previous: tuple | None  # (x_{t−1}, u^m_{t−1}, φ_j(x_{t−1})) or None at t = 0


class AdaptiveOutputLayer(LeafSystem):
    """u^a_t = −K_tᵀ φ_j(x_t) with K_t from Algorithm 4.

    .. pydrake_system::

        name: AdaptiveOutputLayer
        input_ports:
        - state
        - mpc_control
        - hidden_parameters
        output_ports:
        - learning_control
        - output_layer
        - learning_diagnostics

    Each sample t: ũ_{t−1} = g(x_{t−1})^† (x_t − f̄(x_{t−1}, u^m_{t−1})), the
    update law eq. (14) with rate θ, the projection eq. (15) of each column of
    K̄_t onto the ball of radius W̄ (eq. 16), K_0 = 0. When
    ``hidden_parameters`` (= [j, θ_j], from the
    :class:`~drake_deepmpc.systems.feature_trainer.FeatureTrainer`) carries a
    newer j, the features switch to φ_j at that sample (time t_j), after the
    update of K_t, as in Algorithm 3. Then u^a_t = −K_tᵀ φ_j(x_t).

    ``learning_control`` is direct feedthrough of ``state`` (no extra sample
    of delay); ``mpc_control`` (u^m_t) is only stored for the next sample, so
    it has no feedthrough and closes no algebraic loop with the MPC.
    ``output_layer`` is K_t flattened row by row; ``learning_diagnostics`` is
    [projection_active, compute_time_ms, feature_version, state_fault,
    ũ_{t−1}]. A non-finite x_t gives u^a_t = 0, keeps K and sets state_fault.

    Args:
        model: The :class:`ControlAffineModel` (f̄, g^†).
        config: A :class:`ControllerConfig` (``learning`` and u^a_max).
        network: The :class:`~drake_deepmpc.learning.FeatureNetwork`.
        initial_parameters: θ_0 of the hidden layers.
    """

    def __init__(self, model, config, network, initial_parameters):
        super().__init__()
        self.model = model
        self.network = network
        self.adaptation_rate = config.learning.adaptation_rate
        n, m = model.num_states, model.num_inputs
        p, P = network.num_features, network.num_parameters
        self.bound = projection_bound(config.learning_authority, m, p - 1)
        self._K_shape = (p, m)

        self._K = self.DeclareDiscreteState(p * m)
        self._theta = self.DeclareDiscreteState(BasicVector(initial_parameters))
        # [has previous sample, feature version j, x_{t−1}, u^m_{t−1}, φ(x_{t−1})]
        self._previous = self.DeclareDiscreteState(2 + n + m + p)
        self.DeclarePeriodicDiscreteUpdateEvent(model.time_step, 0.0, self._update)

        self._state_port = self.DeclareVectorInputPort("state", n)
        self._mpc_port = self.DeclareVectorInputPort("mpc_control", m)
        self._params_port = self.DeclareVectorInputPort("hidden_parameters", 1 + P)
        self._step_cache = self.DeclareCacheEntry(
            description="adaptive output layer step",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(object()), calc=self._calc_step
            ),
            prerequisites_of_calc={
                self._state_port.ticket(),
                self._params_port.ticket(),
                self.xd_ticket(),
            },
        )
        deps = {self._step_cache.ticket()}
        self.DeclareVectorOutputPort(
            "learning_control",
            m,
            lambda c, out: out.SetFromVector(self._step(c).learning_control),
            prerequisites_of_calc=deps,
        )
        self.DeclareVectorOutputPort(
            "output_layer",
            p * m,
            lambda c, out: out.SetFromVector(self._step(c).K.ravel()),
            prerequisites_of_calc=deps,
        )
        self.DeclareVectorOutputPort(
            "learning_diagnostics",
            len(LEARNING_DIAGNOSTICS) + m,
            lambda c, out: out.SetFromVector(self._step(c).diagnostics()),
            prerequisites_of_calc=deps,
        )

    def step(self, memory: LearningMemory, x, hidden_parameters=None) -> LearningStep:
        """Algorithm 4 and the learning control for one sample, as a pure
        function.

        Args:
            memory: K_{t−1}, θ_j, j and the previous sample.
            x: x_t.
            hidden_parameters: (j', θ_{j'}) offered by the trainer, or None.
        """
        start = time.perf_counter()
        K, active = memory.K, False
        utilde = np.zeros(self.model.num_inputs)
        if not np.all(np.isfinite(x)):
            # A corrupt measurement: no adaptation, no learning control.
            return LearningStep(
                np.zeros(self.model.num_inputs),
                K,
                memory.theta,
                memory.feature_version,
                np.full(self.network.num_features, np.nan),
                False,
                utilde,
                time.perf_counter() - start,
                state_fault=True,
            )
        if memory.previous is not None:
            x_prev, um_prev, phi_prev = memory.previous
            residual = x - self.model.nominal_dynamics(x_prev, um_prev)
            utilde = self.model.g_pinv(x_prev) @ residual
            K_bar = update_output_layer(K, phi_prev, utilde, self.adaptation_rate)
            K, columns = project_columns(K_bar, self.bound)
            active = bool(np.any(columns))
        theta, version = memory.theta, memory.feature_version
        if hidden_parameters is not None and hidden_parameters[0] > version:
            version, theta = hidden_parameters
        phi = self.network.features(theta, x)
        return LearningStep(
            -K.T @ phi,
            K,
            theta,
            version,
            phi,
            active,
            utilde,
            time.perf_counter() - start,
        )

    def memory(self, context) -> LearningMemory:
        """The :class:`LearningMemory` held in ``context``."""
        n, m = self.model.num_states, self.model.num_inputs
        prev = context.get_discrete_state(self._previous).CopyToVector()
        previous = None
        if prev[0] != 0.0:
            previous = (prev[2 : 2 + n], prev[2 + n : 2 + n + m], prev[2 + n + m :])
        return LearningMemory(
            context.get_discrete_state(self._K).CopyToVector().reshape(self._K_shape),
            context.get_discrete_state(self._theta).CopyToVector(),
            int(prev[1]),
            previous,
        )

    def set_memory(self, context, memory: LearningMemory):
        """Stores ``memory`` in ``context`` (e.g. a saved network)."""
        n, m = self.model.num_states, self.model.num_inputs
        context.SetDiscreteState(self._K, np.ravel(memory.K))
        context.SetDiscreteState(self._theta, memory.theta)
        previous = np.zeros(2 + n + m + self.network.num_features)
        previous[1] = memory.feature_version
        if memory.previous is not None:
            previous[0] = 1.0
            previous[2:] = np.concatenate(memory.previous)
        context.SetDiscreteState(self._previous, previous)

    def _hidden_parameters(self, context):
        if not self._params_port.HasValue(context):
            return None
        value = self._params_port.Eval(context)
        return int(value[0]), value[1:]

    def _calc_step(self, context, value):
        value.set_value(
            self.step(
                self.memory(context),
                self._state_port.Eval(context),
                self._hidden_parameters(context),
            )
        )

    def _step(self, context) -> LearningStep:
        return self._step_cache.Eval(context)

    def _update(self, context, discrete_state):
        step = self._step(context)
        x = self._state_port.Eval(context)
        um = self._mpc_port.Eval(context)
        discrete_state.get_mutable_vector(self._K).SetFromVector(step.K.ravel())
        discrete_state.get_mutable_vector(self._theta).SetFromVector(step.theta)
        # After a corrupt sample the next one starts afresh (no update law).
        has_previous = float(not step.state_fault and np.all(np.isfinite(um)))
        previous = np.concatenate(
            [[has_previous, step.feature_version], x, um, step.phi]
        )
        discrete_state.get_mutable_vector(self._previous).SetFromVector(
            np.nan_to_num(previous)
        )
