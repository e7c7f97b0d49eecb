"""Controller diagrams: each is one block with input ``state`` and output
``control``, to drop into any `DiagramBuilder`."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_deepmpc.config import validate_controller_config
from drake_deepmpc.systems.reference_governor import ReferenceGovernor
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


#: Controller builders by the name the experiment and CLI use.
CONTROLLERS = {"tube": build_tube_mpc_controller}
