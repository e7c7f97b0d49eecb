"""Controller diagrams: each is one block with input ``state`` and output
``control``, to drop into any `DiagramBuilder`."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Adder, ConstantVectorSource

from drake_deepmpc.config import validate_controller_config
from drake_deepmpc.learning.features import FeatureNetwork
from drake_deepmpc.systems.adaptive_output_layer import AdaptiveOutputLayer
from drake_deepmpc.systems.feature_trainer import FeatureTrainer
from drake_deepmpc.systems.reference_governor import ReferenceGovernor
from drake_deepmpc.systems.replay_buffer import ReplayBuffer
from drake_deepmpc.systems.tracking_mpc import TrackingMPC


def build_tube_mpc_controller(model, config):
    """Tube MPC: the reference governor and the tracking MPC with u^a = 0.

    The returned `Diagram` has input ports ``state`` (x_t) and ``target``
    (optional: a new set-point x^s makes the governor re-plan) and output
    ports ``control`` (u_t = u^m_t), ``mpc_control``, ``mpc_diagnostics``,
    ``predicted_states``, ``state_reference`` and ``input_reference``.
    ``control`` is direct feedthrough of ``state``: u_t is computed from x_t
    in the same sample.

    Args:
        model: A :class:`~drake_deepmpc.models.ControlAffineModel`.
        config: A :class:`~drake_deepmpc.config.ControllerConfig`; its
            ``learning_authority`` sets Ū = {||u||_inf <= u_max − u^a_max}, so
            a tube baseline can share Deep MPC's reference and Ū.

    Raises:
        ValueError: for an invalid config.
        InfeasibleReferenceError: if eq. (8) has no solution from x_0.
    """
    validate_controller_config(config, model)
    builder = DiagramBuilder()
    governor, mpc = _add_governor_and_mpc(builder, model, config)
    zero = builder.AddNamedSystem(
        "zero_learning_control", ConstantVectorSource(np.zeros(model.num_inputs))
    )
    builder.Connect(zero.get_output_port(), mpc.GetInputPort("learning_control"))
    builder.ExportOutput(mpc.GetOutputPort("mpc_control"), "control")
    _export_diagnostics(builder, governor, mpc)
    diagram = builder.Build()
    diagram.set_name("tube_mpc_controller")
    return diagram


def _add_governor_and_mpc(builder, model, config):
    governor = builder.AddNamedSystem(
        "reference_governor", ReferenceGovernor(model, config)
    )
    mpc = builder.AddNamedSystem("tracking_mpc", TrackingMPC(model, config))
    builder.ExportInput(governor.GetInputPort("state"), "state")
    builder.ConnectInput("state", mpc.GetInputPort("state"))
    builder.ExportInput(governor.GetInputPort("target"), "target")
    for name in ("state_reference", "input_reference"):
        builder.Connect(governor.GetOutputPort(name), mpc.GetInputPort(name))
    return governor, mpc


def _export_diagnostics(builder, governor, mpc):
    for name in ("mpc_control", "mpc_diagnostics", "predicted_states"):
        builder.ExportOutput(mpc.GetOutputPort(name), name)
    for name in ("state_reference", "input_reference"):
        builder.ExportOutput(governor.GetOutputPort(name), name)


def build_deep_mpc_controller(model, config):
    """Deep MPC (Algorithm 3): u_t = u^a_t + u^m_t.

    The reference governor and tracking MPC of
    :func:`build_tube_mpc_controller`, plus the
    :class:`AdaptiveOutputLayer` (u^a_t, wired to the MPC's
    ``learning_control``), the :class:`ReplayBuffer` and the
    :class:`FeatureTrainer`, and an adder. Ports are those of the tube
    controller plus the outputs ``learning_control``, ``output_layer`` (K_t),
    ``learning_diagnostics`` and ``training_diagnostics``. With
    ``config.learning.enabled`` false this returns the tube-MPC controller
    itself.

    Args:
        model: A :class:`~drake_deepmpc.models.ControlAffineModel`.
        config: A :class:`~drake_deepmpc.config.ControllerConfig`.
    """
    if not config.learning.enabled:
        return build_tube_mpc_controller(model, config)
    validate_controller_config(config, model)
    builder = DiagramBuilder()
    governor, mpc = _add_governor_and_mpc(builder, model, config)
    network = FeatureNetwork(model.num_states, config.learning.hidden_sizes)
    theta0 = network.initial_parameters(config.learning.seed)
    layer = builder.AddNamedSystem(
        "adaptive_output_layer", AdaptiveOutputLayer(model, config, network, theta0)
    )
    buffer = builder.AddNamedSystem("replay_buffer", ReplayBuffer(model, config))
    trainer = builder.AddNamedSystem(
        "feature_trainer", FeatureTrainer(model, config, network, theta0)
    )
    adder = builder.AddNamedSystem("control_sum", Adder(2, model.num_inputs))
    builder.ConnectInput("state", layer.GetInputPort("state"))
    builder.ConnectInput("state", buffer.GetInputPort("state"))
    ua = layer.GetOutputPort("learning_control")
    um = mpc.GetOutputPort("mpc_control")
    for port in (
        mpc.GetInputPort("learning_control"),
        buffer.GetInputPort("learning_control"),
        adder.get_input_port(0),
    ):
        builder.Connect(ua, port)
    builder.Connect(um, adder.get_input_port(1))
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
    builder.ExportOutput(adder.get_output_port(), "control")
    _export_diagnostics(builder, governor, mpc)
    for name in ("learning_control", "output_layer", "learning_diagnostics"):
        builder.ExportOutput(layer.GetOutputPort(name), name)
    builder.ExportOutput(
        trainer.GetOutputPort("training_diagnostics"), "training_diagnostics"
    )
    diagram = builder.Build()
    diagram.set_name("deep_mpc_controller")
    return diagram


#: Controller builders by the name the experiment and CLI use.
CONTROLLERS = {"tube": build_tube_mpc_controller, "deep": build_deep_mpc_controller}
