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
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import (
    Adder,
    ConstantVectorSource,
    Gain,
    Saturation,
    ZeroOrderHold,
)

from drake_deepmpc.learning.feature_map import make_feature_map
from drake_deepmpc.systems.adaptive_output_layer import AdaptiveOutputLayer
from drake_deepmpc.systems.constraint_monitor import ConstraintMonitor
from drake_deepmpc.systems.disturbance_observer import DisturbanceObserver
from drake_deepmpc.systems.feature_trainer import FeatureTrainer
from drake_deepmpc.systems.hybrid_learning_control import HybridLearningControl
from drake_deepmpc.systems.reference_governor import ReferenceGovernor
from drake_deepmpc.systems.replay_buffer import ReplayBuffer
from drake_deepmpc.systems.state_estimator import ExtendedKalmanFilter
from drake_deepmpc.systems.tracking_mpc import TrackingMPC

# Outputs of the governor and the MPC that every controller exports.
_MPC_OUTPUTS = ("mpc_control", "mpc_diagnostics", "predicted_states")
_GOVERNOR_OUTPUTS = ("state_reference", "input_reference", "governor_diagnostics")


def _port_accessor(kind, name, doc):
    """A ``get_{kind}_port_{name}()`` method, as Drake's controllers have."""

    def accessor(self):
        if kind == "input":
            return self.GetInputPort(name)
        return self.GetOutputPort(name)

    accessor.__doc__ = doc
    accessor.__name__ = f"get_{kind}_port_{name}"
    return accessor


class _GovernedMpc(Diagram):
    """The reference governor and tracking MPC every controller has, and the
    accessors for them and their ports."""

    def _add_governor_and_mpc(self, builder, model, config, reference_plan):
        """Adds both; returns ``config`` resolved for ``model``, which every
        part of the controller builds from."""
        config = config.resolved(model)
        self._governor = builder.AddNamedSystem(
            "reference_governor", ReferenceGovernor(model, config, reference_plan)
        )
        self._mpc = builder.AddNamedSystem("tracking_mpc", TrackingMPC(model, config))
        self._estimator = None
        if config.estimator.kind != "none":
            self._estimator = builder.AddNamedSystem(
                "state_estimator", ExtendedKalmanFilter(model, config)
            )
            builder.ExportInput(self._estimator.GetInputPort("measurement"), "state")
            self._connect_state(builder, self._governor.GetInputPort("state"))
            for name in ("estimated_state", "estimator_diagnostics"):
                builder.ExportOutput(self._estimator.GetOutputPort(name), name)
        else:
            builder.ExportInput(self._governor.GetInputPort("state"), "state")
        self._connect_state(builder, self._mpc.GetInputPort("state"))
        builder.ExportInput(self._governor.GetInputPort("target"), "target")
        for name in ("state_reference", "input_reference"):
            builder.Connect(
                self._governor.GetOutputPort(name), self._mpc.GetInputPort(name)
            )
        return config

    def _connect_state(self, builder, port):
        """Feeds ``port`` the controller's x_t: the ``state`` input, or the
        estimator's x̂_t when ``estimator.kind`` is "ekf"."""
        if self._estimator is None:
            builder.ConnectInput("state", port)
        else:
            builder.Connect(self._estimator.GetOutputPort("estimated_state"), port)

    def _connect_estimator(self, builder, model, control, learning_control):
        """The estimator's inputs: the applied u_t and ĥ_t = −u^a_t."""
        if self._estimator is None:
            return
        builder.Connect(control, self._estimator.GetInputPort("control"))
        negate = builder.AddNamedSystem(
            "disturbance_estimate", Gain(-1.0, model.num_inputs)
        )
        builder.Connect(learning_control, negate.get_input_port())
        builder.Connect(
            negate.get_output_port(),
            self._estimator.GetInputPort("disturbance_estimate"),
        )

    def _export_diagnostics(self, builder):
        for name in _MPC_OUTPUTS:
            builder.ExportOutput(self._mpc.GetOutputPort(name), name)
        for name in _GOVERNOR_OUTPUTS:
            builder.ExportOutput(self._governor.GetOutputPort(name), name)

    def _add_control_sum(self, builder, model, learning_control, continuous_plant):
        """u_t = u^a_t + u^m_t, with u^a_t also bounding the MPC's first input
        (eq. 10); exported as ``control``. Returns the adder."""
        adder = builder.AddNamedSystem("control_sum", Adder(2, model.num_inputs))
        builder.Connect(learning_control, self._mpc.GetInputPort("learning_control"))
        builder.Connect(learning_control, adder.get_input_port(0))
        builder.Connect(self._mpc.GetOutputPort("mpc_control"), adder.get_input_port(1))
        self._export_control(builder, model, adder.get_output_port(), continuous_plant)
        self._connect_estimator(
            builder, model, adder.get_output_port(), learning_control
        )
        return adder

    def _export_control(self, builder, model, control, continuous_plant):
        """Exports u_t (the port ``control``, in the model's units) as the
        diagram's ``control``: watched by a :class:`ConstraintMonitor`, scaled
        to the actuators' units, and held over the sample when the plant is
        continuous."""
        monitor = self._monitor = builder.AddNamedSystem(
            "constraint_monitor", ConstraintMonitor(model)
        )
        self._connect_state(builder, monitor.GetInputPort("state"))
        builder.Connect(control, monitor.GetInputPort("control"))
        scale = np.asarray(model.actuation_scale, dtype=float)
        if np.any(scale != 1.0):  # no Gain, so no change, for unscaled models
            gain = builder.AddNamedSystem("actuation_scale", Gain(scale))
            builder.Connect(control, gain.get_input_port())
            control = gain.get_output_port()
        if not continuous_plant:
            builder.ExportOutput(control, "control")
        else:
            hold = builder.AddNamedSystem(
                "control_hold", ZeroOrderHold(model.time_step, model.num_inputs)
            )
            builder.Connect(control, hold.get_input_port())
            builder.ExportOutput(hold.get_output_port(), "control")
            # The Simulator publishes at t_k before the updates at t_k, so the
            # held output then still shows u_{k−1}: ``control_sample`` is u_k
            # for whoever logs at t_k.
            builder.ExportOutput(control, "control_sample")
        builder.ExportOutput(
            monitor.GetOutputPort("constraint_diagnostics"), "constraint_diagnostics"
        )

    def _build(self, builder, name):
        builder.BuildInto(self)
        if name:
            self.set_name(name)

    def governor(self) -> ReferenceGovernor:
        """The :class:`ReferenceGovernor`."""
        return self._governor

    def mpc(self) -> TrackingMPC:
        """The :class:`TrackingMPC`."""
        return self._mpc

    def monitor(self) -> ConstraintMonitor:
        """The :class:`ConstraintMonitor`."""
        return self._monitor

    def estimator(self) -> ExtendedKalmanFilter | None:
        """The :class:`ExtendedKalmanFilter` (None with ``estimator.kind``
        "none")."""
        return self._estimator

    get_input_port_state = _port_accessor("input", "state", "x_t.")
    get_input_port_target = _port_accessor(
        "input",
        "target",
        "An optional new set-point x^s: the governor re-plans when it changes.",
    )
    get_output_port_control = _port_accessor(
        "output",
        "control",
        "S u_t (actuators' units): direct feedthrough of ``state``, or with "
        "``continuous_plant`` u_k held over [t_k, t_{k+1}) (no feedthrough).",
    )
    get_output_port_control_sample = _port_accessor(
        "output",
        "control_sample",
        "With ``continuous_plant`` only: S u_t, the value the hold samples at "
        "t_k (evaluate it at sample times only).",
    )
    get_output_port_constraint_diagnostics = _port_accessor(
        "output",
        "constraint_diagnostics",
        "The monitor's ``ConstraintDiagnostics`` (x_t ∈ X, u_t ∈ U).",
    )
    get_output_port_estimated_state = _port_accessor(
        "output",
        "estimated_state",
        'With ``estimator.kind`` "ekf" only: x̂_t, what every part reads.',
    )
    get_output_port_estimator_diagnostics = _port_accessor(
        "output",
        "estimator_diagnostics",
        'With ``estimator.kind`` "ekf" only: the ``EstimatorDiagnostics``.',
    )
    get_output_port_mpc_control = _port_accessor("output", "mpc_control", "u^m_t.")
    get_output_port_mpc_diagnostics = _port_accessor(
        "output", "mpc_diagnostics", "The MPC's ``MpcDiagnostics``."
    )
    get_output_port_predicted_states = _port_accessor(
        "output", "predicted_states", "x_{t..t+N|t}, stacked."
    )
    get_output_port_state_reference = _port_accessor(
        "output", "state_reference", "x^r_{t..t+N}, stacked."
    )
    get_output_port_input_reference = _port_accessor(
        "output", "input_reference", "u^r_{t..t+N−1}, stacked."
    )
    get_output_port_governor_diagnostics = _port_accessor(
        "output", "governor_diagnostics", "The governor's ``GovernorDiagnostics``."
    )


class TubeMpcController(_GovernedMpc):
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
        builder = DiagramBuilder()
        config = self._add_governor_and_mpc(builder, model, config, reference_plan)
        zero = builder.AddNamedSystem(
            "zero_learning_control", ConstantVectorSource(np.zeros(model.num_inputs))
        )
        builder.Connect(
            zero.get_output_port(), self._mpc.GetInputPort("learning_control")
        )
        mpc_control = self._mpc.GetOutputPort("mpc_control")
        self._export_control(builder, model, mpc_control, continuous_plant)
        self._connect_estimator(builder, model, mpc_control, zero.get_output_port())
        self._export_diagnostics(builder)
        self._build(builder, name)


class DeepMpcController(_GovernedMpc):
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
        builder = DiagramBuilder()
        config = self._add_governor_and_mpc(builder, model, config, reference_plan)
        learning = config.learning
        network = make_feature_map(learning, model.num_states, network)
        params0 = network.initial_parameters(learning.seed)
        self._layer = builder.AddNamedSystem(
            "adaptive_output_layer",
            AdaptiveOutputLayer(model, config, network, params0),
        )
        self._buffer = builder.AddNamedSystem(
            "replay_buffer", ReplayBuffer(model, config, network)
        )
        self._trainer = builder.AddNamedSystem(
            "feature_trainer", FeatureTrainer(model, config, network, params0)
        )
        self._wire(builder, model, config, continuous_plant)
        self._export_diagnostics(builder)
        for name_ in ("output_layer", "learning_diagnostics", "apparent_disturbance"):
            builder.ExportOutput(self._layer.GetOutputPort(name_), name_)
        builder.ExportOutput(
            self._trainer.GetOutputPort("training_diagnostics"), "training_diagnostics"
        )
        builder.ExportOutput(
            self._buffer.GetOutputPort("buffer_diagnostics"), "buffer_diagnostics"
        )
        self._build(builder, name)

    def _wire(self, builder, model, config, continuous_plant):
        layer, buffer, trainer = self._layer, self._buffer, self._trainer
        self._connect_state(builder, layer.GetInputPort("state"))
        ua = self._add_learning_control(builder, model, config)
        adder = self._add_control_sum(builder, model, ua, continuous_plant)
        self._connect_layer_input(builder, adder)
        network_output = layer.GetOutputPort("learning_control")
        if buffer.HasInputPort("state"):  # labels: the network's output
            self._connect_state(builder, buffer.GetInputPort("state"))
            builder.Connect(network_output, buffer.GetInputPort("learning_control"))
        else:  # labels: the measured disturbance
            for name in ("previous_state", "disturbance_estimate"):
                builder.Connect(layer.GetOutputPort(name), buffer.GetInputPort(name))
        builder.Connect(
            buffer.GetOutputPort("replay_buffer"), trainer.GetInputPort("replay_buffer")
        )
        builder.Connect(
            layer.GetOutputPort("output_layer"), trainer.GetInputPort("output_layer")
        )
        # The trainer's offer at t is the φ_j the layer uses at t; it has no
        # feedthrough, so the buffer reading it closes no algebraic loop.
        for system in (layer, buffer):
            builder.Connect(
                trainer.GetOutputPort("hidden_parameters"),
                system.GetInputPort("hidden_parameters"),
            )

    def _add_learning_control(self, builder, model, config):
        """The u^a_t port the MPC and the control sum read (exported as
        ``learning_control``): the layer's."""
        ua = self._layer.GetOutputPort("learning_control")
        builder.ExportOutput(ua, "learning_control")
        return ua

    def _connect_layer_input(self, builder, adder):
        """The layer's ``mpc_control``: u^m_t, the input its eq. (14)
        subtracts with f̄."""
        builder.Connect(
            self._mpc.GetOutputPort("mpc_control"),
            self._layer.GetInputPort("mpc_control"),
        )

    def layer(self) -> AdaptiveOutputLayer:
        """The :class:`AdaptiveOutputLayer`."""
        return self._layer

    def buffer(self) -> ReplayBuffer:
        """The :class:`ReplayBuffer`."""
        return self._buffer

    def trainer(self) -> FeatureTrainer:
        """The :class:`FeatureTrainer`."""
        return self._trainer

    get_output_port_learning_control = _port_accessor(
        "output", "learning_control", "u^a_t."
    )
    get_output_port_output_layer = _port_accessor(
        "output", "output_layer", "K_t, flattened row by row."
    )
    get_output_port_learning_diagnostics = _port_accessor(
        "output", "learning_diagnostics", "The layer's ``LearningDiagnostics``."
    )
    get_output_port_apparent_disturbance = _port_accessor(
        "output",
        "apparent_disturbance",
        "ũ_{t−1} = g^†(x_t − f̄(x_{t−1}, u^m_{t−1})).",
    )
    get_output_port_training_diagnostics = _port_accessor(
        "output", "training_diagnostics", "The trainer's ``TrainingDiagnostics``."
    )
    get_output_port_buffer_diagnostics = _port_accessor(
        "output", "buffer_diagnostics", "The buffer's ``BufferDiagnostics``."
    )


class ObserverMpcController(_GovernedMpc):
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
    """

    def __init__(
        self, model, config, name=None, reference_plan=None, *, continuous_plant=False
    ):
        super().__init__()
        builder = DiagramBuilder()
        config = self._add_governor_and_mpc(builder, model, config, reference_plan)
        observer = self._observer = builder.AddNamedSystem(
            "disturbance_observer", DisturbanceObserver(model, config)
        )
        self._connect_state(builder, observer.GetInputPort("state"))
        adder = self._add_control_sum(
            builder,
            model,
            observer.GetOutputPort("learning_control"),
            continuous_plant,
        )
        builder.Connect(adder.get_output_port(), observer.GetInputPort("control"))
        self._export_diagnostics(builder)
        for name_ in (
            "learning_control",
            "disturbance_estimate",
            "observer_diagnostics",
        ):
            builder.ExportOutput(observer.GetOutputPort(name_), name_)
        self._build(builder, name)

    def observer(self) -> DisturbanceObserver:
        """The :class:`DisturbanceObserver`."""
        return self._observer

    get_output_port_learning_control = _port_accessor(
        "output", "learning_control", "u^a_t = clip(−ŵ_t, ±u^a_max)."
    )
    get_output_port_disturbance_estimate = _port_accessor(
        "output", "disturbance_estimate", "ŵ_t."
    )
    get_output_port_observer_diagnostics = _port_accessor(
        "output", "observer_diagnostics", "The observer's ``ObserverDiagnostics``."
    )


class HybridMpcController(DeepMpcController):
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
    """

    def _add_learning_control(self, builder, model, config):
        self._observer = builder.AddNamedSystem(
            "disturbance_observer", DisturbanceObserver(model, config)
        )
        self._hybrid = builder.AddNamedSystem(
            "hybrid_learning_control",
            HybridLearningControl(model.num_inputs, config.learning_authority),
        )
        self._connect_state(builder, self._observer.GetInputPort("state"))
        builder.Connect(
            self._layer.GetOutputPort("learning_control"),
            self._hybrid.GetInputPort("map_control"),
        )
        builder.Connect(
            self._observer.GetOutputPort("disturbance_estimate"),
            self._hybrid.GetInputPort("disturbance_estimate"),
        )
        builder.Connect(
            self._layer.GetOutputPort("map_correction"),
            self._observer.GetInputPort("map_correction"),
        )
        ua = self._hybrid.GetOutputPort("learning_control")
        builder.ExportOutput(ua, "learning_control")
        builder.ExportOutput(
            self._layer.GetOutputPort("learning_control"), "map_control"
        )
        builder.ExportOutput(
            self._hybrid.GetOutputPort("observer_part"), "observer_part"
        )
        for name_ in ("disturbance_estimate", "observer_diagnostics"):
            builder.ExportOutput(self._observer.GetOutputPort(name_), name_)
        return ua

    def _connect_layer_input(self, builder, adder):
        builder.Connect(adder.get_output_port(), self._hybrid.GetInputPort("control"))
        residual = self._hybrid.GetOutputPort("residual_control")
        builder.Connect(residual, self._layer.GetInputPort("mpc_control"))
        builder.Connect(residual, self._observer.GetInputPort("control"))

    def observer(self) -> DisturbanceObserver:
        """The :class:`DisturbanceObserver` (of the map's miss)."""
        return self._observer

    def hybrid(self) -> HybridLearningControl:
        """The :class:`HybridLearningControl` that sums the two parts."""
        return self._hybrid

    get_output_port_learning_control = _port_accessor(
        "output", "learning_control", "u^a_t = clip(u^map_t − ŵ_t, ±u^a_max)."
    )
    get_output_port_map_control = _port_accessor(
        "output", "map_control", "The learned map's part, −K_tᵀφ_j(x_t)."
    )
    get_output_port_observer_part = _port_accessor(
        "output", "observer_part", "The observer's part of u^a_t, after the clip."
    )
    get_output_port_disturbance_estimate = _port_accessor(
        "output", "disturbance_estimate", "ŵ_t, the observer's estimate of the miss."
    )
    get_output_port_observer_diagnostics = _port_accessor(
        "output", "observer_diagnostics", "The observer's ``ObserverDiagnostics``."
    )


class OracleMpcController(_GovernedMpc):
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
    as in Deep MPC.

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
    """

    def __init__(
        self, model, config, name=None, reference_plan=None, *, continuous_plant=False
    ):
        super().__init__()
        builder = DiagramBuilder()
        config = self._add_governor_and_mpc(builder, model, config, reference_plan)
        m, bound = model.num_inputs, config.learning_authority
        negate = builder.AddNamedSystem("negate", Gain(-1.0, m))
        clip = builder.AddNamedSystem(
            "authority", Saturation(np.full(m, -bound), np.full(m, bound))
        )
        builder.ExportInput(negate.get_input_port(), "disturbance")
        builder.Connect(negate.get_output_port(), clip.get_input_port())
        ua = clip.get_output_port()
        self._add_control_sum(builder, model, ua, continuous_plant)
        builder.ExportOutput(ua, "learning_control")
        self._export_diagnostics(builder)
        self._build(builder, name)

    get_input_port_disturbance = _port_accessor(
        "input", "disturbance", "The true h(x_t), in the model's input units."
    )


def build_tube_mpc_controller(
    model, config, name=None, reference_plan=None, *, continuous_plant=False
) -> TubeMpcController:
    """A :class:`TubeMpcController` (ports ``state`` → ``control``).

    Args:
        model: A :class:`~drake_deepmpc.models.ControlAffineModel`.
        config: A :class:`~drake_deepmpc.config.ControllerConfig`.
        name: The diagram's name (none: Drake names it when it is added).
        reference_plan: The governor's plan from x_0 to x^s if the caller has
            it; solved here otherwise.
        continuous_plant: True for a plant without a sample of its own
            (``control`` is then held over each sample).

    Raises:
        ValueError: for an invalid config.
        InfeasibleReferenceError: if eq. (8) has no solution from x_0.
    """
    return TubeMpcController(
        model, config, name, reference_plan, continuous_plant=continuous_plant
    )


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
    false the :class:`TubeMpcController` (ports ``state`` → ``control``).

    Args:
        model: A :class:`~drake_deepmpc.models.ControlAffineModel`.
        config: A :class:`~drake_deepmpc.config.ControllerConfig`.
        name: The diagram's name (none: Drake names it when it is added).
        reference_plan: The governor's plan from x_0 to x^s if the caller has
            it; solved here otherwise.
        continuous_plant: True for a plant without a sample of its own
            (``control`` is then held over each sample).
        network: The feature map φ, as for :class:`DeepMpcController`: a
            ``torch.nn.Module`` of your own or a
            :class:`~drake_deepmpc.learning.feature_map.FeatureMap`; None:
            ``learning.network``'s, else the built-in MLP.

    Raises:
        ValueError: for an invalid config.
        InfeasibleReferenceError: if eq. (8) has no solution from x_0.
    """
    if not config.learning.enabled:
        return TubeMpcController(
            model, config, name, reference_plan, continuous_plant=continuous_plant
        )
    return DeepMpcController(
        model,
        config,
        name,
        reference_plan,
        continuous_plant=continuous_plant,
        network=network,
    )


def build_hybrid_mpc_controller(
    model,
    config,
    name=None,
    reference_plan=None,
    *,
    continuous_plant=False,
    network=None,
) -> HybridMpcController:
    """A :class:`HybridMpcController`: Deep MPC's learned map plus a one-step
    observer on its miss (ports ``state`` → ``control``).

    Args:
        model: A :class:`~drake_deepmpc.models.ControlAffineModel`.
        config: A :class:`~drake_deepmpc.config.ControllerConfig`.
        name: The diagram's name (none: Drake names it when it is added).
        reference_plan: The governor's plan from x_0 to x^s if the caller has
            it; solved here otherwise.
        continuous_plant: True for a plant without a sample of its own
            (``control`` is then held over each sample).
        network: The feature map φ, as for :class:`DeepMpcController`: a
            ``torch.nn.Module`` of your own or a
            :class:`~drake_deepmpc.learning.feature_map.FeatureMap`; None:
            ``learning.network``'s, else the built-in MLP.

    Raises:
        ValueError: for an invalid config.
        InfeasibleReferenceError: if eq. (8) has no solution from x_0.
    """
    return HybridMpcController(
        model,
        config,
        name,
        reference_plan,
        continuous_plant=continuous_plant,
        network=network,
    )


def build_oracle_mpc_controller(
    model, config, name=None, reference_plan=None, *, continuous_plant=False
) -> OracleMpcController:
    """An :class:`OracleMpcController` (ports ``state`` and ``disturbance``
    → ``control``), a study's reference row (h cancelled when the input
    acts); not in :data:`CONTROLLERS`.

    Args:
        model: A :class:`~drake_deepmpc.models.ControlAffineModel`.
        config: A :class:`~drake_deepmpc.config.ControllerConfig`.
        name: The diagram's name (none: Drake names it when it is added).
        reference_plan: The governor's plan from x_0 to x^s if the caller has
            it; solved here otherwise.
        continuous_plant: True for a plant without a sample of its own
            (``control`` is then held over each sample).

    Raises:
        ValueError: for an invalid config.
        InfeasibleReferenceError: if eq. (8) has no solution from x_0.
    """
    return OracleMpcController(
        model, config, name, reference_plan, continuous_plant=continuous_plant
    )


def build_observer_mpc_controller(
    model, config, name=None, reference_plan=None, *, continuous_plant=False
) -> ObserverMpcController:
    """An :class:`ObserverMpcController` (ports ``state`` → ``control``).

    Args:
        model: A :class:`~drake_deepmpc.models.ControlAffineModel`.
        config: A :class:`~drake_deepmpc.config.ControllerConfig`.
        name: The diagram's name (none: Drake names it when it is added).
        reference_plan: The governor's plan from x_0 to x^s if the caller has
            it; solved here otherwise.
        continuous_plant: True for a plant without a sample of its own
            (``control`` is then held over each sample).

    Raises:
        ValueError: for an invalid config.
        InfeasibleReferenceError: if eq. (8) has no solution from x_0.
    """
    return ObserverMpcController(
        model, config, name, reference_plan, continuous_plant=continuous_plant
    )


#: Controller builders by the name the experiment and CLI use.
CONTROLLERS = {
    "tube": build_tube_mpc_controller,
    "deep": build_deep_mpc_controller,
    "observer": build_observer_mpc_controller,
    "hybrid": build_hybrid_mpc_controller,
}
