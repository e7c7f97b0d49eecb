"""The network in the main loop: features φ_j and the adapted output layer K_t
(Algorithm 4)."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from pydrake.common.containers import namedview
from pydrake.common.value import AbstractValue

from drake_deepmpc.learning.adaptation import make_projection, update_output_layer
from drake_deepmpc.numerics import all_finite
from drake_deepmpc.systems.context_scratch import declare_model_scratch
from drake_deepmpc.systems.sampled_system import SampledSystem
from drake_deepmpc.systems.state_input import eval_state

#: The ``learning_diagnostics`` output port: ``projection_active`` (eq. 15
#: scaled a column of K̄_t), ``compute_time_ms``, ``feature_version`` (j of
#: the features φ_j in use), ``state_fault`` (x_t was not finite),
#: ``clipped`` (a feature beyond ±1 took u^a_t past the projection's bound),
#: ``feature_fault`` (φ_j(x_t) was not finite) and ``feature_peak``,
#: max_k abs(φ_k(x_t)) over the network's features (the projections bound u^a
#: for features in [−1, 1]: above 1, it left them).
LearningDiagnostics = namedview(
    "LearningDiagnostics",
    [
        "projection_active",
        "compute_time_ms",
        "feature_version",
        "state_fault",
        "clipped",
        "feature_fault",
        "feature_peak",
    ],
)


class UnboundedFeaturesWarning(RuntimeWarning):
    """A run's features left [−1, 1] (see :func:`unbounded_features_warning`)."""


def unbounded_features_warning(controller, diagnostics):
    """The end-of-run warning of a layer whose features left [−1, 1], or None.

    Args:
        controller: The controller's name, for the text.
        diagnostics: The run's ``learning_diagnostics`` log, (T, fields).
    """
    book = LearningDiagnostics(np.asarray(diagnostics, dtype=float).T)
    beyond = int(np.sum(book.feature_peak > 1.0))
    if not beyond:
        return None
    return (
        f"the features of {controller} left [−1, 1] in {beyond} of "
        f"{len(book.feature_peak)} samples (largest |φ_k(x)| = "
        f"{np.max(book.feature_peak):.3g}); the projection bounds u^a by "
        "u^a_max only for features in [−1, 1], so the layer clipped u^a at its "
        f"guaranteed bound in {int(np.sum(book.clipped))} of them. End the "
        "network in a bounded function (tanh, sin, cos, softsign); see "
        "docs/own_network.md."
    )


# The memory groups of (x_{t−1}, u^m_{t−1}, φ_j(x_{t−1})).
_PREVIOUS = ("previous_state", "previous_mpc_control", "previous_features")


@dataclass
class HiddenParameters:
    """The hidden-layer parameters of the features φ_j, as the trainer offers
    them on its ``hidden_parameters`` port."""

    version: int  # j
    params: np.ndarray  # flat, as the feature map takes them
    # learning.training_target "joint": K trained with φ_j (flat, inside the
    # output layer's set), which the main loop takes at t_j; None otherwise.
    output_layer: np.ndarray | None = None


@dataclass
class LearningStep:
    """One sample of the adaptive output layer."""

    learning_control: np.ndarray  # u^a_t = −K_tᵀ φ_j(x_t)
    K: np.ndarray  # K_t, (n_2+1, m)
    params: np.ndarray  # hidden-layer parameters of φ_j
    feature_version: int  # j
    phi: np.ndarray  # φ_j(x_t)
    projection_active: bool  # eq. (15) scaled a column of K̄_t
    apparent_disturbance: np.ndarray  # ũ_{t−1} (zeros at t = 0)
    compute_time: float  # [s]
    state_fault: bool = False  # x_t was not finite: u^a_t = 0, K kept
    clipped: bool = False  # −K_tᵀφ_j(x_t) exceeded the projection's bound
    feature_fault: bool = False  # φ_j(x_t) was not finite: u^a_t = 0
    # δ_t = K_tᵀφ_j(x_{t−1}) − K_{t−1}ᵀφ_{j'}(x_{t−1}) (j' the features of
    # t−1): how far this sample's update moved the map's value at x_{t−1};
    # None without a previous sample.
    map_correction: np.ndarray | None = None
    feature_peak: float = 0.0  # max_k |φ_k(x_t)|, k >= 1 (0 at a fault)
    # (x_{t−1}, ĥ(x_{t−1}) = ũ_{t−1} − u^a_{t−1}): the disturbance the last
    # sample met, where the update law could compute it; None otherwise.
    disturbance_sample: tuple | None = None

    def disturbance_sample_vectors(self, n, m):
        """(x_{t−1}, ĥ(x_{t−1})), NaN where there is none.

        Args:
            n: The state's dimension (of the NaN x_{t−1}).
            m: The input's dimension (of the NaN ĥ).
        """
        if self.disturbance_sample is None:
            return np.full(n, np.nan), np.full(m, np.nan)
        return self.disturbance_sample

    def diagnostics(self):
        """The ``learning_diagnostics`` vector (a :data:`LearningDiagnostics`)."""
        # In LearningDiagnostics' field order.
        return np.array(
            [
                self.projection_active,
                1e3 * self.compute_time,
                self.feature_version,
                self.state_fault,
                self.clipped,
                self.feature_fault,
                self.feature_peak,
            ],
            dtype=float,
        )

    def map_correction_vector(self, m):
        """δ_t, zeros where there is none.

        Args:
            m: The input's dimension (of the zeros).
        """
        return np.zeros(m) if self.map_correction is None else self.map_correction


@dataclass
class LearningMemory:
    """What Algorithm 4 carries from t−1 to t (all of it lives in a Context)."""

    K: np.ndarray
    params: np.ndarray
    feature_version: int
    previous: tuple | None  # (x_{t−1}, u^m_{t−1}, φ_j(x_{t−1})) or None at t = 0


class AdaptiveOutputLayer(SampledSystem):
    """u^a_t = −K_tᵀ φ_j(x_t) with K_t from Algorithm 4.

    .. pydrake_system::

        name: AdaptiveOutputLayer
        input_ports:
        - state
        - mpc_control
        - hidden_parameters (optional)
        output_ports:
        - learning_control
        - output_layer
        - learning_diagnostics
        - apparent_disturbance
        - previous_state
        - disturbance_estimate
        - map_correction

    Each sample t: ũ_{t−1} = g(x_{t−1})^† (x_t − f̄(x_{t−1}, u^m_{t−1})), the
    update law eq. (14) with rate θ, the projection of each column of K̄_t
    (``learning.projection``: eq. (15) onto the ball of radius W̄ of eq. (16),
    or onto the ℓ1 ball of radius u^a_max; see
    :mod:`~drake_deepmpc.learning.adaptation`), K_0 = 0. When
    ``hidden_parameters`` (an abstract :class:`HiddenParameters`, from the
    :class:`~drake_deepmpc.systems.feature_trainer.FeatureTrainer`) carries a
    newer j, the features switch to φ_j at that sample (time t_j), after the
    update of K_t, as in Algorithm 3; unconnected, φ_0 stays. An offer that
    carries an ``output_layer`` (``learning.training_target: joint``)
    replaces K_t with it. With ``learning.handover: continuous`` K_t then
    takes one step of eq. (14) with θ = 1 on φ_{j+1}(x_t) toward the output
    the old features gave, K_tᵀ φ_j(x_t), and is projected: u^a_t does not
    jump at t_j while the projection does not bind. Then
    u^a_t = −K_tᵀ φ_j(x_t), clipped at the bound the projection guarantees
    for features in [−1, 1] (it binds only for a network whose features
    exceed them, and sets ``clipped``).

    ``learning_control`` is direct feedthrough of ``state`` (no extra sample
    of delay); ``mpc_control`` (u^m_t) is only stored for the next sample, so
    it has no feedthrough and closes no algebraic loop with the MPC.
    ``output_layer`` is K_t flattened row by row (row k: the weights of
    feature φ_k); ``learning_diagnostics`` is a :data:`LearningDiagnostics`
    [projection_active, compute_time_ms, feature_version, state_fault,
    clipped, feature_fault, feature_peak];
    ``apparent_disturbance`` is ũ_{t−1}; ``previous_state`` and
    ``disturbance_estimate`` are x_{t−1} and ĥ(x_{t−1}) = ũ_{t−1} − u^a_{t−1}
    (on eq. (1), h(x_{t−1}) itself), the labelled pair the replay buffer
    records with ``learning.labels: disturbance`` (NaN when there is no
    previous sample). ``map_correction`` is δ_t = K_tᵀφ_j(x_{t−1}) −
    K_{t−1}ᵀφ_{j'}(x_{t−1}), by how much this sample's update (and a switch
    of features, j' → j) moved the map's estimate of h at x_{t−1} (zeros
    without a previous sample): what the hybrid's observer must no longer
    count (docs/observer.md). A non-finite x_t gives u^a_t = 0, keeps K and
    sets state_fault; a non-finite φ_j(x_t) at a finite x_t gives u^a_t = 0,
    keeps K_t and sets feature_fault; either way the next sample starts
    afresh (no update law).

    Args:
        model: The :class:`ControlAffineModel` (f̄, g^†).
        learning: The ``learning`` section (``adaptation_rate``,
            ``projection``, ``handover``).
        learning_authority: u^a_max, the projection's bound on u^a.
        network: The feature map φ, a
            :class:`~drake_deepmpc.learning.feature_map.FeatureMap`.
        initial_parameters: The hidden-layer parameters of φ_0.
    """

    def __init__(
        self, model, learning, learning_authority, network, initial_parameters
    ):
        super().__init__(model.time_step)
        self.model = model
        self._model = declare_model_scratch(self, model)
        self.network = network
        self.adaptation_rate = learning.adaptation_rate
        self.handover = learning.handover
        n, m = model.num_states, model.num_inputs
        p = network.num_features
        self.projection = make_projection(
            learning.projection, learning_authority, m, p - 1
        )
        self.bound = self.projection.radius
        self._K_shape = (p, m)

        self.declare_memory(
            K=p * m,
            params=initial_parameters,
            has_previous=1,
            feature_version=1,
            previous_state=n,
            previous_mpc_control=m,
            previous_features=p,
        )
        self._state_port = self.DeclareVectorInputPort("state", n)
        self._mpc_port = self.DeclareVectorInputPort("mpc_control", m)
        self._params_port = self.DeclareAbstractInputPort(
            "hidden_parameters",
            AbstractValue.Make(HiddenParameters(0, np.array(initial_parameters))),
        )
        self.declare_step(
            "adaptive output layer step", [self._state_port, self._params_port]
        )
        self.declare_step_output("learning_control", m, lambda s: s.learning_control)
        self.declare_step_output("output_layer", p * m, lambda s: s.K.ravel())
        self.declare_step_output(
            "learning_diagnostics",
            len(LearningDiagnostics.get_fields()),
            LearningStep.diagnostics,
        )
        self.declare_step_output(
            "apparent_disturbance", m, lambda s: s.apparent_disturbance
        )
        self.declare_step_output(
            "previous_state", n, lambda s: s.disturbance_sample_vectors(n, m)[0]
        )
        self.declare_step_output(
            "disturbance_estimate", m, lambda s: s.disturbance_sample_vectors(n, m)[1]
        )
        self.declare_step_output(
            "map_correction", m, lambda s: s.map_correction_vector(m)
        )

    def step(
        self,
        memory: LearningMemory,
        x,
        hidden_parameters: HiddenParameters = None,
        model=None,
    ) -> LearningStep:
        """Algorithm 4 and the learning control for one sample, as a pure
        function.

        Args:
            memory: K_{t−1}, the parameters of φ_j, j and the previous sample.
            x: x_t.
            hidden_parameters: The trainer's offer, or None.
            model: The model to evaluate (None: :attr:`model`; a Context's
                samples evaluate that Context's own copy).
        """
        start = time.perf_counter()
        model = self.model if model is None else model
        K, active = memory.K, False
        x = np.asarray(x, dtype=float)
        if not all_finite(x):
            # A corrupt measurement: no adaptation, no learning control.
            return LearningStep(
                np.zeros(self.model.num_inputs),
                K,
                memory.params,
                memory.feature_version,
                np.full(self.network.num_features, np.nan),
                False,
                np.zeros(self.model.num_inputs),
                time.perf_counter() - start,
                state_fault=True,
            )
        if memory.previous is not None:
            x_prev, um_prev, phi_prev = memory.previous
            residual = x - model.nominal_dynamics(x_prev, um_prev)
            utilde = model.g_pinv(x_prev) @ residual
            K_bar = update_output_layer(K, phi_prev, utilde, self.adaptation_rate)
            K, columns = self.projection.project(K_bar)
            active = bool(columns.any())
            # u^a_{t−1} = −K_{t−1}ᵀ φ(x_{t−1}), so ĥ = ũ_{t−1} − u^a_{t−1}.
            previous_map = memory.K.T @ phi_prev
            sample = (x_prev, utilde + previous_map)
        else:
            utilde, sample = np.zeros(self.model.num_inputs), None
        params, version = memory.params, memory.feature_version
        if hidden_parameters is not None and hidden_parameters.version > version:
            phi_old = self.network.features(params, x)
            version, params = hidden_parameters.version, hidden_parameters.params
            K_old = K
            if hidden_parameters.output_layer is not None:
                K = np.reshape(hidden_parameters.output_layer, self._K_shape)
            if self.handover == "continuous":
                # One step of eq. (14) with θ = 1 on the new features toward
                # the output of the old ones at x_t, then projected.
                phi_new = self.network.features(params, x)
                jump = K_old.T @ phi_old - K.T @ phi_new
                K = self.projection.project(update_output_layer(K, phi_new, jump, 1.0))[
                    0
                ]
        correction = None
        if memory.previous is not None:
            phi_at_prev = phi_prev
            if version != memory.feature_version:  # φ_j switched at t
                phi_at_prev = self.network.features(params, x_prev)
            correction = K.T @ phi_at_prev - previous_map
            if not all_finite(correction):  # new features failing at x_{t−1}
                correction = None
        phi = self.network.features(params, x)
        # A network that fails at a finite x_t gives no learning control, and
        # the next sample does not update K with this φ.
        fault = not all_finite(phi)
        ua = np.zeros(self.model.num_inputs) if fault else -K.T @ phi
        bound = self.projection.learning_control_bound
        clipped = bool(np.abs(ua).max() > bound)
        return LearningStep(
            np.clip(ua, -bound, bound) if clipped else ua,
            K,
            params,
            version,
            phi,
            active,
            utilde,
            time.perf_counter() - start,
            disturbance_sample=sample,
            clipped=clipped,
            feature_fault=fault,
            map_correction=correction,
            feature_peak=0.0 if fault else float(np.abs(phi[1:]).max(initial=0.0)),
        )

    def learning_memory(self, context) -> LearningMemory:
        """The :class:`LearningMemory` held in ``context``.

        Args:
            context: This system's Context.
        """
        return self._learning_memory(self.memory(context))

    def set_learning_memory(self, context, memory: LearningMemory):
        """Stores ``memory`` in ``context`` (e.g. a saved network's).

        Args:
            context: This system's Context, written.
            memory: The :class:`LearningMemory` stored.
        """
        self.set_memory(
            context,
            K=memory.K,
            params=memory.params,
            feature_version=memory.feature_version,
            **self._previous_groups(memory.previous),
        )

    def _learning_memory(self, memory):
        previous = None
        if memory.has_previous[0]:
            # In _PREVIOUS' order.
            previous = (
                memory.previous_state,
                memory.previous_mpc_control,
                memory.previous_features,
            )
        return LearningMemory(
            memory.K.reshape(self._K_shape),
            memory.params,
            int(memory.feature_version[0]),
            previous,
        )

    def _previous_groups(self, previous):
        """The groups of (x_{t−1}, u^m_{t−1}, φ_j(x_{t−1})), or None."""
        n, m = self.model.num_states, self.model.num_inputs
        values = previous or (
            np.zeros(n),
            np.zeros(m),
            np.zeros(self.network.num_features),
        )
        return {"has_previous": float(previous is not None)} | dict(
            zip(_PREVIOUS, values)
        )

    def calc_step(self, context, memory):
        return self.step(
            self._learning_memory(memory),
            eval_state(self, self._state_port, context),
            self._hidden_parameters(context),
            self._model(context),
        )

    def update_memory(self, context, step, memory):
        um = self._mpc_port.Eval(context)
        # After a corrupt sample the next one starts afresh (no update law).
        fresh = step.state_fault or step.feature_fault or not all_finite(um)
        memory.K = np.ravel(step.K)
        memory.params = step.params
        memory.feature_version = step.feature_version
        if fresh:
            for name, value in self._previous_groups(None).items():
                setattr(memory, name, value)
        else:  # (x_t, u^m_t, φ_j(x_t)), the next sample's previous one
            memory.has_previous = 1.0
            memory.previous_state = self._state_port.Eval(context)
            memory.previous_mpc_control = um
            memory.previous_features = step.phi

    def _hidden_parameters(self, context):
        if not self._params_port.HasValue(context):
            return None
        return self._params_port.Eval(context)
