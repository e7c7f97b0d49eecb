"""The controllers: each is one `Diagram` with input ``state`` and output
``control``, to drop into any `DiagramBuilder`.

Every controller computes u_t from x_t in the same sample. ``control`` is
u_t in the actuators' units, τ = S u_t (S = ``model.actuation_scale``; a
`Gain` only when some scale is not 1); everything else (u^a, u^m, the
references, the diagnostics) is in the model's units. With
``continuous_plant=True`` a `ZeroOrderHold` of period Ts holds ``control``:
u_k, computed from x(t_k), over [t_k, t_{k+1}), so an integrator's substeps
read the held value instead of re-solving the MPC.

With ``estimator.kind: ekf`` an
:class:`~drake_deepmpc.systems.state_estimator.ExtendedKalmanFilter` reads
``state`` as the measurement y_t = x_t + v_t, and every part (the governor's
checks, the MPC, the observer, the learning's labels, the constraint
monitor) reads its x̂_t instead; the controller then also exports
``estimated_state`` and ``estimator_diagnostics``. Its prediction takes the
applied u_t and ĥ_t = −u^a_t, the controller's own estimate of h.

Each controller's constructor assembles its Diagram in one place from the
functions of :mod:`~drake_deepmpc.controller_parts`, which add parts to a
`DiagramBuilder`; the ``build_*`` functions are the constructors
(``build_deep_mpc_controller`` also gives tube MPC when learning is off).
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import Diagram
from pydrake.systems.primitives import (
    ConstantVectorSource,
    Gain,
    Saturation,
)

from drake_deepmpc.controller_parts import (
    add_control_sum,
    add_learned_map,
    add_observer,
    export_control,
    export_learned_map,
    export_outputs,
    start_controller,
)
from drake_deepmpc.systems.adaptive_output_layer import AdaptiveOutputLayer
from drake_deepmpc.systems.constraint_monitor import ConstraintMonitor
from drake_deepmpc.systems.disturbance_observer import DisturbanceObserver
from drake_deepmpc.systems.feature_trainer import FeatureTrainer
from drake_deepmpc.systems.hybrid_learning_control import HybridLearningControl
from drake_deepmpc.systems.reference_governor import ReferenceGovernor
from drake_deepmpc.systems.replay_buffer import ReplayBuffer
from drake_deepmpc.systems.state_estimator import ExtendedKalmanFilter
from drake_deepmpc.systems.tracking_mpc import TrackingMPC


class _Controller(Diagram):
    """The accessors every controller has (Drake's controllers' style)."""

    def _build_into(self, builder, name, parts, monitor):
        self._parts, self._monitor = parts, monitor
        builder.BuildInto(self)
        if name:
            self.set_name(name)

    def governor(self) -> ReferenceGovernor:
        """The :class:`ReferenceGovernor`."""
        return self._parts.governor

    def mpc(self) -> TrackingMPC:
        """The :class:`TrackingMPC`."""
        return self._parts.mpc

    def monitor(self) -> ConstraintMonitor:
        """The :class:`ConstraintMonitor`."""
        return self._monitor

    def estimator(self) -> ExtendedKalmanFilter | None:
        """The :class:`ExtendedKalmanFilter` (None with ``estimator.kind``
        "none")."""
        return self._parts.estimator

    def get_input_port_state(self):
        """x_t (the measurement y_t with an ``estimator.kind`` other than "none")."""
        return self.GetInputPort("state")

    def get_input_port_target(self):
        """An optional new set-point x^s: the governor re-plans when it changes."""
        return self.GetInputPort("target")

    def get_output_port_control(self):
        """S u_t (actuators' units): direct feedthrough of ``state``, or with
        ``continuous_plant`` u_k held over [t_k, t_{k+1}) (no feedthrough)."""
        return self.GetOutputPort("control")

    def get_output_port_control_sample(self):
        """With ``continuous_plant`` only: S u_t, the value the hold samples
        at t_k (evaluate it at sample times only)."""
        return self.GetOutputPort("control_sample")

    def get_output_port_constraint_diagnostics(self):
        """The monitor's ``ConstraintDiagnostics`` (x_t ∈ X, u_t ∈ U)."""
        return self.GetOutputPort("constraint_diagnostics")

    def get_output_port_mpc_diagnostics(self):
        """The MPC's ``MpcDiagnostics``."""
        return self.GetOutputPort("mpc_diagnostics")


class TubeMpcController(_Controller):
    """Tube MPC: the reference governor and the tracking MPC with u^a = 0.

    .. pydrake_system::

        name: TubeMpcController
        input_ports:
        - state
        - target (optional)
        output_ports:
        - control
        - constraint_diagnostics
        - mpc_control
        - mpc_diagnostics
        - predicted_states
        - state_reference
        - input_reference
        - governor_diagnostics

    ``control`` = S u^m_t is direct feedthrough of ``state``: u_t is computed
    from x_t in the same sample (held over the sample with
    ``continuous_plant``). ``constraint_diagnostics`` is the
    :class:`ConstraintMonitor`'s on x_t and u_t. The other outputs are those
    of the :class:`TrackingMPC` and the :class:`ReferenceGovernor`, whose
    docs give their layouts.

    Args:
        model: A :class:`~drake_deepmpc.models.ControlAffineModel`.
        config: A :class:`~drake_deepmpc.config.ControllerConfig`; its
            ``learning_authority`` sets Ū = [input_lower + u^a_max,
            input_upper − u^a_max] per component, so a tube baseline can
            share Deep MPC's reference and Ū.
        name: The diagram's name (none: Drake names it when it is added).
        reference_plan: The governor's plan from x_0 to x^s if the caller has
            it (``other.governor().default_plan`` of a controller on the same
            model and config); solved here otherwise.
        continuous_plant: True when the plant is continuous (no sample of
            its own): ``control`` is then held by a `ZeroOrderHold` of period
            Ts, so the MPC solves once per sample, and ``control_sample``
            (u_k at t_k) is exported too. False (a discrete plant): ``control``
            is direct feedthrough of ``state``.

    Raises:
        ValueError: for an invalid config.
        InfeasibleReferenceError: if eq. (8) has no solution from x_0.
    """

    def __init__(
        self, model, config, name=None, reference_plan=None, *, continuous_plant=False
    ):
        super().__init__()
        builder, config, parts = start_controller(model, config, reference_plan)
        zero = builder.AddNamedSystem(
            "zero_learning_control", ConstantVectorSource(np.zeros(model.num_inputs))
        )
        ua = zero.get_output_port()
        builder.Connect(ua, parts.mpc.GetInputPort("learning_control"))
        control = parts.mpc.GetOutputPort("mpc_control")
        monitor = export_control(builder, parts, model, control, ua, continuous_plant)
        self._build_into(builder, name, parts, monitor)


class _LearningController(_Controller):
    """The accessors of a controller with a learned map."""

    def layer(self) -> AdaptiveOutputLayer:
        """The map's :class:`AdaptiveOutputLayer`."""
        return self._learned.layer

    def buffer(self) -> ReplayBuffer:
        """The :class:`ReplayBuffer`."""
        return self._learned.buffer

    def trainer(self) -> FeatureTrainer:
        """The :class:`FeatureTrainer`."""
        return self._learned.trainer


class DeepMpcController(_LearningController):
    """Deep MPC (Algorithm 3): u_t = u^a_t + u^m_t.

    .. pydrake_system::

        name: DeepMpcController
        input_ports:
        - state
        - target (optional)
        output_ports:
        - control
        - constraint_diagnostics
        - mpc_control
        - mpc_diagnostics
        - predicted_states
        - state_reference
        - input_reference
        - governor_diagnostics
        - learning_control
        - output_layer
        - learning_diagnostics
        - apparent_disturbance
        - training_diagnostics
        - buffer_diagnostics

    The reference governor and tracking MPC of :class:`TubeMpcController`,
    plus the :class:`AdaptiveOutputLayer` (u^a_t, wired to the MPC's
    ``learning_control``), the :class:`ReplayBuffer`, the
    :class:`FeatureTrainer` and an adder. The trainer's
    ``hidden_parameters`` reach the layer and the buffer (which selects on
    φ_j with ``learning.selection: features``, and reports σ_min of φ_j in
    either mode). The outputs beyond the tube controller's are the layer's,
    the trainer's and the buffer's (their docs give the layouts).

    Args:
        model: A :class:`~drake_deepmpc.models.ControlAffineModel`.
        config: A :class:`~drake_deepmpc.config.ControllerConfig` with
            ``learning.enabled``.
        name: The diagram's name (none: Drake names it when it is added).
        reference_plan: As for :class:`TubeMpcController`.
        continuous_plant: As for :class:`TubeMpcController`.
        network: The feature map φ: a ``torch.nn.Module`` of the user's
            (wrapped in a
            :class:`~drake_deepmpc.learning.torch_feature_map.TorchFeatureMap`)
            or a :class:`~drake_deepmpc.learning.feature_map.FeatureMap`;
            None: ``learning.network``'s, else the built-in MLP of
            ``learning.hidden_sizes``. The one object reaches the layer, the
            buffer and the trainer.

    Raises:
        ValueError: for an invalid config, or ``learning.enabled`` false.
        InfeasibleReferenceError: if eq. (8) has no solution from x_0.
    """

    def __init__(
        self,
        model,
        config,
        name=None,
        reference_plan=None,
        *,
        continuous_plant=False,
        network=None,
    ):
        super().__init__()
        if not config.learning.enabled:
            raise ValueError(
                "learning.enabled=False is invalid for a DeepMpcController; "
                "allowed: True (build_deep_mpc_controller gives tube MPC then)"
            )
        builder, config, parts = start_controller(model, config, reference_plan)
        learned = self._learned = add_learned_map(
            builder, parts, model, config, network
        )
        ua = learned.layer.GetOutputPort("learning_control")
        builder.ExportOutput(ua, "learning_control")
        control = add_control_sum(builder, parts, model, ua)
        monitor = export_control(builder, parts, model, control, ua, continuous_plant)
        # The layer's eq. (14) subtracts u^m_t with f̄.
        builder.Connect(
            parts.mpc.GetOutputPort("mpc_control"),
            learned.layer.GetInputPort("mpc_control"),
        )
        parts.connect_correction(builder, learned.layer.GetOutputPort("map_correction"))
        export_learned_map(builder, learned)
        self._build_into(builder, name, parts, monitor)


class ObserverMpcController(_Controller):
    """Offset-free MPC with a disturbance observer: u_t = u^a_t + u^m_t with
    u^a_t = −ŵ_t, the baseline a control engineer tries first.

    .. pydrake_system::

        name: ObserverMpcController
        input_ports:
        - state
        - target (optional)
        output_ports:
        - control
        - constraint_diagnostics
        - mpc_control
        - mpc_diagnostics
        - predicted_states
        - state_reference
        - input_reference
        - governor_diagnostics
        - learning_control
        - disturbance_estimate
        - observer_diagnostics

    The reference governor and tracking MPC of :class:`TubeMpcController`,
    plus the :class:`DisturbanceObserver` (u^a_t, wired to the MPC's
    ``learning_control``, so eq. (10) bounds u^m_t by U − u^a_t as in Deep
    MPC) and an adder. The observer's ``control`` input is the adder's
    output u_t; it has no direct feedthrough, so there is no algebraic loop.

    Args:
        model: A :class:`~drake_deepmpc.models.ControlAffineModel`.
        config: A :class:`~drake_deepmpc.config.ControllerConfig`
            (``observer.gain``; ``learning_authority`` bounds ||u^a||_inf and
            sets Ū as for Deep MPC).
        name: The diagram's name (none: Drake names it when it is added).
        reference_plan: As for :class:`TubeMpcController`.
        continuous_plant: As for :class:`TubeMpcController`.

    Raises:
        ValueError: for an invalid config.
        InfeasibleReferenceError: if eq. (8) has no solution from x_0.
    """

    def __init__(
        self, model, config, name=None, reference_plan=None, *, continuous_plant=False
    ):
        super().__init__()
        builder, config, parts = start_controller(model, config, reference_plan)
        observer = self._observer = add_observer(builder, parts, model, config)
        ua = observer.GetOutputPort("learning_control")
        control = add_control_sum(builder, parts, model, ua)
        monitor = export_control(builder, parts, model, control, ua, continuous_plant)
        builder.Connect(control, observer.GetInputPort("control"))
        parts.connect_correction(builder, observer.GetOutputPort("estimate_correction"))
        export_outputs(
            builder,
            observer,
            ("learning_control", "disturbance_estimate", "observer_diagnostics"),
        )
        self._build_into(builder, name, parts, monitor)

    def observer(self) -> DisturbanceObserver:
        """The :class:`DisturbanceObserver`."""
        return self._observer


class HybridMpcController(_LearningController):
    """Deep MPC's learned map plus a one-step observer on what the map
    misses: u^a_t = clip(−K_tᵀφ_j(x_t) − ŵ_t, ±u^a_max).

    .. pydrake_system::

        name: HybridMpcController
        input_ports:
        - state
        - target (optional)
        output_ports:
        - control
        - constraint_diagnostics
        - mpc_control
        - mpc_diagnostics
        - predicted_states
        - state_reference
        - input_reference
        - governor_diagnostics
        - learning_control
        - map_control
        - observer_part
        - output_layer
        - learning_diagnostics
        - apparent_disturbance
        - training_diagnostics
        - buffer_diagnostics
        - disturbance_estimate
        - observer_diagnostics

    The systems of :class:`DeepMpcController` and of
    :class:`ObserverMpcController`, joined by a :class:`HybridLearningControl`:
    the map (layer, buffer, trainer) learns h as in Deep MPC, measured
    against u_t − u^map_t so that its update law (eq. 14) and its labels see
    its own error whatever the observer cancels; the observer (gain
    ``observer.gain``) estimates, from the same input and the layer's
    ``map_correction``, what the map misses after its update at t,
    h(x_{t−1}) − K_tᵀφ_j(x_{t−1}) with γ = 1, so an error the map corrects
    is not corrected again, and adds −ŵ_t. The sum is clipped once, to the
    learning authority, which also bounds the MPC's u^m_t by eq. (10).
    ``learning_control`` is that u^a_t, ``map_control`` the map's part
    −K_tᵀφ_j(x_t) and ``observer_part`` the observer's part after the clip;
    ``disturbance_estimate`` is ŵ_t. A lag-one observer cancels only what
    stays from one sample to the next; the map cancels what it has learned
    at x_t itself, and the observer takes the rest.

    Args:
        model, config, name, reference_plan, continuous_plant, network: As
            for :class:`DeepMpcController` (``config.observer`` too).

    Raises:
        ValueError: for an invalid config.
        InfeasibleReferenceError: if eq. (8) has no solution from x_0.
    """

    def __init__(
        self,
        model,
        config,
        name=None,
        reference_plan=None,
        *,
        continuous_plant=False,
        network=None,
    ):
        super().__init__()
        builder, config, parts = start_controller(model, config, reference_plan)
        learned = self._learned = add_learned_map(
            builder, parts, model, config, network
        )
        layer = learned.layer
        observer = self._observer = add_observer(builder, parts, model, config)
        hybrid = self._hybrid = builder.AddNamedSystem(
            "hybrid_learning_control",
            HybridLearningControl(model.num_inputs, config.learning_authority),
        )
        map_control = layer.GetOutputPort("learning_control")
        builder.Connect(map_control, hybrid.GetInputPort("map_control"))
        builder.Connect(
            observer.GetOutputPort("disturbance_estimate"),
            hybrid.GetInputPort("disturbance_estimate"),
        )
        builder.Connect(
            layer.GetOutputPort("map_correction"),
            observer.GetInputPort("map_correction"),
        )
        ua = hybrid.GetOutputPort("learning_control")
        builder.ExportOutput(ua, "learning_control")
        builder.ExportOutput(map_control, "map_control")
        export_outputs(builder, hybrid, ("observer_part",))
        export_outputs(
            builder, observer, ("disturbance_estimate", "observer_diagnostics")
        )
        control = add_control_sum(builder, parts, model, ua)
        monitor = export_control(builder, parts, model, control, ua, continuous_plant)
        # The map and the observer both measure against u_t − u^map_t.
        builder.Connect(control, hybrid.GetInputPort("control"))
        residual = hybrid.GetOutputPort("residual_control")
        builder.Connect(residual, layer.GetInputPort("mpc_control"))
        builder.Connect(residual, observer.GetInputPort("control"))
        # ŵ follows the map's δ_t, so the observer's c_t is the hybrid's.
        parts.connect_correction(builder, observer.GetOutputPort("estimate_correction"))
        export_learned_map(builder, learned)
        self._build_into(builder, name, parts, monitor)

    def observer(self) -> DisturbanceObserver:
        """The :class:`DisturbanceObserver` (of the map's miss)."""
        return self._observer

    def hybrid(self) -> HybridLearningControl:
        """The :class:`HybridLearningControl` that sums the two parts."""
        return self._hybrid


class OracleMpcController(_Controller):
    """The reference a learned u^a is measured against: u^a_t =
    clip(−h(x_t), ±u^a_max) from the true disturbance, which no robot
    measures (a study's reference row, not a controller to deploy).

    .. pydrake_system::

        name: OracleMpcController
        input_ports:
        - state
        - target (optional)
        - disturbance
        output_ports:
        - control
        - constraint_diagnostics
        - mpc_control
        - mpc_diagnostics
        - predicted_states
        - state_reference
        - input_reference
        - governor_diagnostics
        - learning_control

    The reference governor and tracking MPC of :class:`TubeMpcController`
    with u^a_t from ``disturbance``, the plant's h(x_t) in the model's input
    units (:func:`~drake_deepmpc.closed_loop.build_closed_loop` connects it),
    negated and clipped to the learning authority, so eq. (10) bounds u^m_t
    as in Deep MPC. ``disturbance`` reaches ``control``, ``learning_control``
    and the MPC's and the monitor's outputs in its sample (direct
    feedthrough); the plant's h(x_t) is of its state alone, so that closes
    no algebraic loop.

    What it bounds: behind an actuator with a delay or a lag
    (:class:`~drake_deepmpc.world.actuator_dynamics.ActuatedPlant`)
    ``build_closed_loop`` also feeds u^a_t to the actuator's
    ``bypass_control``, so u^a_t reaches the plant at the sample it is
    computed for and cancels h(x_t) when it acts, while u^m_t passes the
    delay and the lag. Its error is then that of the MPC on the plant with
    h removed (within u^a_max): what h-cancellation, however exact, cannot
    remove, the error the unmodelled actuator causes. It is no lower bound
    on a u^a that also compensates the actuator's effect on u^m (a learned
    map can learn part of it), and ``control`` (u^a_t + u^m_t, as logged)
    is the command, not the input the plant feels.

    Args:
        model, config, name, reference_plan, continuous_plant: As for
            :class:`TubeMpcController`.

    Raises:
        ValueError: for an invalid config.
        InfeasibleReferenceError: if eq. (8) has no solution from x_0.
    """

    def __init__(
        self, model, config, name=None, reference_plan=None, *, continuous_plant=False
    ):
        super().__init__()
        builder, config, parts = start_controller(model, config, reference_plan)
        m, bound = model.num_inputs, config.learning_authority
        negate = builder.AddNamedSystem("negate", Gain(-1.0, m))
        clip = builder.AddNamedSystem(
            "authority", Saturation(np.full(m, -bound), np.full(m, bound))
        )
        builder.ExportInput(negate.get_input_port(), "disturbance")
        builder.Connect(negate.get_output_port(), clip.get_input_port())
        ua = clip.get_output_port()
        control = add_control_sum(builder, parts, model, ua)
        monitor = export_control(builder, parts, model, control, ua, continuous_plant)
        builder.ExportOutput(ua, "learning_control")
        self._build_into(builder, name, parts, monitor)

    def get_input_port_disturbance(self):
        """The true h(x_t), in the model's input units."""
        return self.GetInputPort("disturbance")


# One way to build each: the builders are the constructors (their classes
# document the arguments).
build_tube_mpc_controller = TubeMpcController
build_observer_mpc_controller = ObserverMpcController
build_hybrid_mpc_controller = HybridMpcController
build_oracle_mpc_controller = OracleMpcController


def build_deep_mpc_controller(
    model,
    config,
    name=None,
    reference_plan=None,
    *,
    continuous_plant=False,
    network=None,
):
    """A :class:`DeepMpcController`, or with ``config.learning.enabled``
    false the :class:`TubeMpcController`.

    Args:
        model, config, name, reference_plan, continuous_plant, network: As
            for :class:`DeepMpcController`.

    Raises:
        ValueError: for an invalid config.
        InfeasibleReferenceError: if eq. (8) has no solution from x_0.
    """
    arguments = (model, config, name, reference_plan)
    if not config.learning.enabled:
        return TubeMpcController(*arguments, continuous_plant=continuous_plant)
    return DeepMpcController(
        *arguments, continuous_plant=continuous_plant, network=network
    )


#: Controller builders by the name the experiment and CLI use (the oracle,
#: a study's reference row, is not among them).
CONTROLLERS = {
    "tube": build_tube_mpc_controller,
    "deep": build_deep_mpc_controller,
    "observer": build_observer_mpc_controller,
    "hybrid": build_hybrid_mpc_controller,
}
