"""The parts every controller is assembled from, each a function that adds
systems to a `DiagramBuilder` and wires them: the governed MPC (which starts
the builder), the control sum and its output, the learned map, the observer."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Adder, Gain, ZeroOrderHold

from drake_deepmpc.learning.feature_map import make_feature_map
from drake_deepmpc.planning.reference_planner import ReferencePlanner
from drake_deepmpc.systems.adaptive_output_layer import AdaptiveOutputLayer
from drake_deepmpc.systems.constraint_monitor import ConstraintMonitor
from drake_deepmpc.systems.disturbance_observer import DisturbanceObserver
from drake_deepmpc.systems.feature_trainer import FeatureTrainer
from drake_deepmpc.systems.reference_governor import ReferenceGovernor
from drake_deepmpc.systems.replay_buffer import ReplayBuffer
from drake_deepmpc.systems.state_estimator import ExtendedKalmanFilter
from drake_deepmpc.systems.tracking_mpc import TrackingMPC


@dataclass(frozen=True)
class GovernedMpc:
    """The parts every controller has: the governor, the MPC and, with
    ``estimator.kind`` other than "none", the estimator whose x̂_t every part reads."""

    governor: ReferenceGovernor
    mpc: TrackingMPC
    estimator: ExtendedKalmanFilter | None

    def connect_state(self, builder, port):
        """Feeds ``port`` the controller's x_t: the ``state`` input, or the
        estimator's x̂_t.

        Args:
            builder: The `DiagramBuilder` of the controller.
            port: The input port that reads x_t.
        """
        if self.estimator is None:
            builder.ConnectInput("state", port)
        else:
            builder.Connect(self.estimator.GetOutputPort("estimated_state"), port)

    def connect_correction(self, builder, port):
        """Feeds the estimator, if any, the controller's correction c_t of its
        estimate of h at x_{t−1} (the estimator's ``disturbance_correction``).

        Args:
            builder: The `DiagramBuilder` of the controller.
            port: The output port of c_t (the map's δ_t, the observer's c_t).
        """
        if self.estimator is not None:
            builder.Connect(port, self.estimator.GetInputPort("disturbance_correction"))


@dataclass(frozen=True)
class LearnedMap:
    """The systems of one learned feature map (:func:`add_learned_map`)."""

    layer: AdaptiveOutputLayer
    buffer: ReplayBuffer
    trainer: FeatureTrainer


def export_outputs(builder, system, names):
    """Exports ``system``'s outputs ``names`` under the same names.

    Args:
        builder: The `DiagramBuilder` of the controller.
        system: A system added to ``builder``.
        names: Its output ports' names.
    """
    for name in names:
        builder.ExportOutput(system.GetOutputPort(name), name)


def start_controller(model, config, reference_plan):
    """A controller's `DiagramBuilder` with the governor, the MPC (and the
    estimator) of ``config`` resolved for ``model``; exports ``state`` and
    ``target``. Returns (builder, resolved config, :class:`GovernedMpc`).

    Args:
        model: The :class:`~drake_deepmpc.models.ControlAffineModel`.
        config: The controller's config.
        reference_plan: The governor's plan from x_0 to x^s, or None.
    """
    config = config.resolved(model)
    builder = DiagramBuilder()
    planner = ReferencePlanner(model, config)
    governor = builder.AddNamedSystem(
        "reference_governor",
        ReferenceGovernor(
            model, planner, config.governor, config.mpc.horizon, reference_plan
        ),
    )
    mpc = builder.AddNamedSystem(
        "tracking_mpc", TrackingMPC(model, config.mpc, config.learning_authority)
    )
    estimator = None
    if config.estimator.kind != "none":
        estimator = builder.AddNamedSystem(
            "state_estimator", ExtendedKalmanFilter(model, config.estimator)
        )
        builder.ExportInput(estimator.GetInputPort("measurement"), "state")
    else:
        builder.ExportInput(governor.GetInputPort("state"), "state")
    parts = GovernedMpc(governor, mpc, estimator)
    if estimator is not None:
        parts.connect_state(builder, governor.GetInputPort("state"))
        export_outputs(builder, estimator, ("estimated_state", "estimator_diagnostics"))
    parts.connect_state(builder, mpc.GetInputPort("state"))
    builder.ExportInput(governor.GetInputPort("target"), "target")
    for name in ("state_reference", "input_reference"):
        builder.Connect(governor.GetOutputPort(name), mpc.GetInputPort(name))
    return builder, config, parts


def add_control_sum(builder, parts, model, learning_control):
    """u_t = u^a_t + u^m_t, with u^a_t also bounding the MPC's first input
    (eq. 10). Returns u_t's port.

    Args:
        builder: The `DiagramBuilder` of the controller.
        parts: The controller's :class:`GovernedMpc`.
        model: The :class:`~drake_deepmpc.models.ControlAffineModel`.
        learning_control: The output port of u^a_t.
    """
    adder = builder.AddNamedSystem("control_sum", Adder(2, model.num_inputs))
    builder.Connect(learning_control, parts.mpc.GetInputPort("learning_control"))
    builder.Connect(learning_control, adder.get_input_port(0))
    builder.Connect(parts.mpc.GetOutputPort("mpc_control"), adder.get_input_port(1))
    return adder.get_output_port()


def export_control(builder, parts, model, control, learning_control, continuous_plant):
    """Exports u_t (``control``, in the model's units) as the diagram's
    ``control``: watched by a :class:`ConstraintMonitor`, scaled to the
    actuators' units, held over the sample when the plant is continuous; and
    feeds the estimator u_t and ĥ_t = −u^a_t. Exports the MPC's and the
    governor's outputs too. Returns the monitor.

    Args:
        builder: The `DiagramBuilder` of the controller.
        parts: The controller's :class:`GovernedMpc`.
        model: The :class:`~drake_deepmpc.models.ControlAffineModel`.
        control: The output port of u_t (the model's units).
        learning_control: The output port of u^a_t.
        continuous_plant: Hold ``control`` over each sample.
    """
    monitor = builder.AddNamedSystem("constraint_monitor", ConstraintMonitor(model))
    parts.connect_state(builder, monitor.GetInputPort("state"))
    builder.Connect(control, monitor.GetInputPort("control"))
    applied = control
    scale = np.asarray(model.actuation_scale, dtype=float)
    if np.any(scale != 1.0):  # no Gain, so no change, for unscaled models
        gain = builder.AddNamedSystem("actuation_scale", Gain(scale))
        builder.Connect(applied, gain.get_input_port())
        applied = gain.get_output_port()
    if not continuous_plant:
        builder.ExportOutput(applied, "control")
    else:
        hold = builder.AddNamedSystem(
            "control_hold", ZeroOrderHold(model.time_step, model.num_inputs)
        )
        builder.Connect(applied, hold.get_input_port())
        builder.ExportOutput(hold.get_output_port(), "control")
        # The Simulator publishes at t_k before the updates at t_k, so the
        # held output then still shows u_{k−1}: ``control_sample`` is u_k
        # for whoever logs at t_k.
        builder.ExportOutput(applied, "control_sample")
    export_outputs(builder, monitor, ("constraint_diagnostics",))
    export_outputs(
        builder, parts.mpc, ("mpc_control", "mpc_diagnostics", "predicted_states")
    )
    export_outputs(
        builder,
        parts.governor,
        ("state_reference", "input_reference", "governor_diagnostics"),
    )
    if parts.estimator is not None:
        builder.Connect(control, parts.estimator.GetInputPort("control"))
        negate = builder.AddNamedSystem(
            "disturbance_estimate", Gain(-1.0, model.num_inputs)
        )
        builder.Connect(learning_control, negate.get_input_port())
        builder.Connect(
            negate.get_output_port(),
            parts.estimator.GetInputPort("disturbance_estimate"),
        )
    return monitor


def add_learned_map(builder, parts, model, config, network) -> LearnedMap:
    """Adds the layer, the buffer and the trainer of one feature map and
    wires them to each other and to x_t (not the layer's ``mpc_control``).

    Args:
        builder: The `DiagramBuilder` of the controller.
        parts: The controller's :class:`GovernedMpc`.
        model: The :class:`~drake_deepmpc.models.ControlAffineModel`.
        config: The controller's config, resolved for ``model``.
        network: The feature map φ (a torch module or a FeatureMap), or
            None: ``learning.network``'s, else the built-in MLP.
    """
    learning = config.learning
    network = make_feature_map(learning, model.num_states, network)
    params0 = network.initial_parameters(learning.seed)
    ua_max = config.learning_authority
    layer = builder.AddNamedSystem(
        "adaptive_output_layer",
        AdaptiveOutputLayer(model, learning, ua_max, network, params0),
    )
    buffer = builder.AddNamedSystem(
        "replay_buffer", ReplayBuffer(model, learning, network)
    )
    trainer = builder.AddNamedSystem(
        "feature_trainer", FeatureTrainer(model, learning, ua_max, network, params0)
    )
    parts.connect_state(builder, layer.GetInputPort("state"))
    if buffer.HasInputPort("state"):  # labels: the network's output
        parts.connect_state(builder, buffer.GetInputPort("state"))
        builder.Connect(
            layer.GetOutputPort("learning_control"),
            buffer.GetInputPort("learning_control"),
        )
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
    return LearnedMap(layer, buffer, trainer)


def export_learned_map(builder, learned):
    """Exports the learned map's diagnostics.

    Args:
        builder: The `DiagramBuilder` of the controller.
        learned: The :class:`LearnedMap` of :func:`add_learned_map`.
    """
    export_outputs(
        builder,
        learned.layer,
        ("output_layer", "learning_diagnostics", "apparent_disturbance"),
    )
    export_outputs(builder, learned.trainer, ("training_diagnostics",))
    export_outputs(builder, learned.buffer, ("buffer_diagnostics",))


def add_observer(builder, parts, model, config):
    """Adds the observer, reading x_t; returns it.

    Args:
        builder: The `DiagramBuilder` of the controller.
        parts: The controller's :class:`GovernedMpc`.
        model: The :class:`~drake_deepmpc.models.ControlAffineModel`.
        config: The controller's config, resolved for ``model``.
    """
    observer = builder.AddNamedSystem(
        "disturbance_observer",
        DisturbanceObserver(model, config.observer, config.learning_authority),
    )
    parts.connect_state(builder, observer.GetInputPort("state"))
    return observer
