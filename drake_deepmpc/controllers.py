"""The controllers: each is one `Diagram` with input ``state`` and output
``control``, to drop into any `DiagramBuilder`."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import Adder, ConstantVectorSource

from drake_deepmpc.learning.features import FeatureNetwork
from drake_deepmpc.systems.adaptive_output_layer import AdaptiveOutputLayer
from drake_deepmpc.systems.disturbance_observer import DisturbanceObserver
from drake_deepmpc.systems.feature_trainer import FeatureTrainer
from drake_deepmpc.systems.reference_governor import ReferenceGovernor
from drake_deepmpc.systems.replay_buffer import ReplayBuffer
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
        config.validate(model)
        self._governor = builder.AddNamedSystem(
            "reference_governor", ReferenceGovernor(model, config, reference_plan)
        )
        self._mpc = builder.AddNamedSystem("tracking_mpc", TrackingMPC(model, config))
        builder.ExportInput(self._governor.GetInputPort("state"), "state")
        builder.ConnectInput("state", self._mpc.GetInputPort("state"))
        builder.ExportInput(self._governor.GetInputPort("target"), "target")
        for name in ("state_reference", "input_reference"):
            builder.Connect(
                self._governor.GetOutputPort(name), self._mpc.GetInputPort(name)
            )

    def _export_diagnostics(self, builder):
        for name in _MPC_OUTPUTS:
            builder.ExportOutput(self._mpc.GetOutputPort(name), name)
        for name in _GOVERNOR_OUTPUTS:
            builder.ExportOutput(self._governor.GetOutputPort(name), name)

    def _add_control_sum(self, builder, model, learning_control):
        """u_t = u^a_t + u^m_t, with u^a_t also bounding the MPC's first input
        (eq. 10); exported as ``control``. Returns the adder."""
        adder = builder.AddNamedSystem("control_sum", Adder(2, model.num_inputs))
        builder.Connect(learning_control, self._mpc.GetInputPort("learning_control"))
        builder.Connect(learning_control, adder.get_input_port(0))
        builder.Connect(self._mpc.GetOutputPort("mpc_control"), adder.get_input_port(1))
        builder.ExportOutput(adder.get_output_port(), "control")
        return adder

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

    get_input_port_state = _port_accessor("input", "state", "x_t.")
    get_input_port_target = _port_accessor(
        "input",
        "target",
        "An optional new set-point x^s: the governor re-plans when it changes.",
    )
    get_output_port_control = _port_accessor(
        "output", "control", "u_t, direct feedthrough of ``state``."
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
        - mpc_control
        - mpc_diagnostics
        - predicted_states
        - state_reference
        - input_reference
        - governor_diagnostics

    ``control`` = u^m_t is direct feedthrough of ``state``: u_t is computed
    from x_t in the same sample. The other outputs are those of the
    :class:`TrackingMPC` and the :class:`ReferenceGovernor`, whose docs give
    their layouts.

    Args:
        model: A :class:`~drake_deepmpc.models.ControlAffineModel`.
        config: A :class:`~drake_deepmpc.config.ControllerConfig`; its
            ``learning_authority`` sets Ū = {||u||_inf <= u_max − u^a_max}, so
            a tube baseline can share Deep MPC's reference and Ū.
        name: The diagram's name (none: Drake names it when it is added).
        reference_plan: The governor's plan from x_0 to x^s if the caller has
            it (``other.governor().default_plan`` of a controller on the same
            model and config); solved here otherwise.

    Raises:
        ValueError: for an invalid config.
        InfeasibleReferenceError: if eq. (8) has no solution from x_0.
    """

    def __init__(self, model, config, name=None, reference_plan=None):
        super().__init__()
        builder = DiagramBuilder()
        self._add_governor_and_mpc(builder, model, config, reference_plan)
        zero = builder.AddNamedSystem(
            "zero_learning_control", ConstantVectorSource(np.zeros(model.num_inputs))
        )
        builder.Connect(
            zero.get_output_port(), self._mpc.GetInputPort("learning_control")
        )
        builder.ExportOutput(self._mpc.GetOutputPort("mpc_control"), "control")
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

    The reference governor and tracking MPC of :class:`TubeMpcController`,
    plus the :class:`AdaptiveOutputLayer` (u^a_t, wired to the MPC's
    ``learning_control``), the :class:`ReplayBuffer`, the
    :class:`FeatureTrainer` and an adder. The outputs beyond the tube
    controller's are the layer's and the trainer's (their docs give the
    layouts).

    Args:
        model: A :class:`~drake_deepmpc.models.ControlAffineModel`.
        config: A :class:`~drake_deepmpc.config.ControllerConfig` with
            ``learning.enabled``.
        name: The diagram's name (none: Drake names it when it is added).
        reference_plan: As for :class:`TubeMpcController`.
    """

    def __init__(self, model, config, name=None, reference_plan=None):
        super().__init__()
        if not config.learning.enabled:
            raise ValueError(
                "learning.enabled=False is invalid for a DeepMpcController; "
                "allowed: True (build_deep_mpc_controller gives tube MPC then)"
            )
        builder = DiagramBuilder()
        self._add_governor_and_mpc(builder, model, config, reference_plan)
        learning = config.learning
        network = FeatureNetwork(model.num_states, learning.hidden_sizes)
        params0 = network.initial_parameters(learning.seed)
        self._layer = builder.AddNamedSystem(
            "adaptive_output_layer",
            AdaptiveOutputLayer(model, config, network, params0),
        )
        self._buffer = builder.AddNamedSystem(
            "replay_buffer", ReplayBuffer(model, config)
        )
        self._trainer = builder.AddNamedSystem(
            "feature_trainer", FeatureTrainer(model, config, network, params0)
        )
        self._wire(builder, model)
        self._export_diagnostics(builder)
        for name_ in (
            "learning_control",
            "output_layer",
            "learning_diagnostics",
            "apparent_disturbance",
        ):
            builder.ExportOutput(self._layer.GetOutputPort(name_), name_)
        builder.ExportOutput(
            self._trainer.GetOutputPort("training_diagnostics"), "training_diagnostics"
        )
        self._build(builder, name)

    def _wire(self, builder, model):
        layer, buffer, trainer, mpc = (
            self._layer,
            self._buffer,
            self._trainer,
            self._mpc,
        )
        builder.ConnectInput("state", layer.GetInputPort("state"))
        ua = layer.GetOutputPort("learning_control")
        um = mpc.GetOutputPort("mpc_control")
        self._add_control_sum(builder, model, ua)
        if buffer.HasInputPort("state"):  # labels: the network's output
            builder.ConnectInput("state", buffer.GetInputPort("state"))
            builder.Connect(ua, buffer.GetInputPort("learning_control"))
        else:  # labels: the measured disturbance
            for name in ("previous_state", "disturbance_estimate"):
                builder.Connect(layer.GetOutputPort(name), buffer.GetInputPort(name))
        builder.Connect(um, layer.GetInputPort("mpc_control"))
        builder.Connect(
            buffer.GetOutputPort("replay_buffer"), trainer.GetInputPort("replay_buffer")
        )
        builder.Connect(
            layer.GetOutputPort("output_layer"), trainer.GetInputPort("output_layer")
        )
        builder.Connect(
            trainer.GetOutputPort("hidden_parameters"),
            layer.GetInputPort("hidden_parameters"),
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
    """

    def __init__(self, model, config, name=None, reference_plan=None):
        super().__init__()
        builder = DiagramBuilder()
        self._add_governor_and_mpc(builder, model, config, reference_plan)
        observer = self._observer = builder.AddNamedSystem(
            "disturbance_observer", DisturbanceObserver(model, config)
        )
        builder.ConnectInput("state", observer.GetInputPort("state"))
        adder = self._add_control_sum(
            builder, model, observer.GetOutputPort("learning_control")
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


def build_tube_mpc_controller(
    model, config, name=None, reference_plan=None
) -> TubeMpcController:
    """A :class:`TubeMpcController` (ports ``state`` → ``control``)."""
    return TubeMpcController(model, config, name, reference_plan)


def build_deep_mpc_controller(model, config, name=None, reference_plan=None):
    """A :class:`DeepMpcController`, or with ``config.learning.enabled``
    false the :class:`TubeMpcController` (ports ``state`` → ``control``)."""
    if not config.learning.enabled:
        return TubeMpcController(model, config, name, reference_plan)
    return DeepMpcController(model, config, name, reference_plan)


def build_observer_mpc_controller(
    model, config, name=None, reference_plan=None
) -> ObserverMpcController:
    """An :class:`ObserverMpcController` (ports ``state`` → ``control``)."""
    return ObserverMpcController(model, config, name, reference_plan)


#: Controller builders by the name the experiment and CLI use.
CONTROLLERS = {
    "tube": build_tube_mpc_controller,
    "deep": build_deep_mpc_controller,
    "observer": build_observer_mpc_controller,
}
