"""What an actuator does to its command before the plant feels it: a
transport delay of whole samples and a first-order lag, which the
controller's model does not have."""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import BasicVector, Diagram, DiagramBuilder, LeafSystem

from drake_deepmpc.validation import require


class ActuatorDynamics(LeafSystem):
    """The applied input v_k of a command u_k delayed by d samples and then
    lagged: w_k = u_{k−d} (0 for k < d), v_k = a v_{k−1} + (1 − a) w_k with
    a = exp(−Ts/τ) and v_{−1} = 0 (τ = 0: no lag, v_k = w_k).

    .. pydrake_system::

        name: ActuatorDynamics
        input_ports:
        - control
        - bypass_control (optional)
        output_ports:
        - applied_control

    The discrete state [u_{k−d}, …, u_{k−1}, v_{k−1}] is updated every Ts
    from the command at t_k, so ``applied_control`` at t_k is v_k, what a
    plant sampled at t_k reads. It has direct feedthrough from ``control``
    only when d = 0 (then v_k depends on u_k).

    ``bypass_control`` c_k, when connected, is a part of u_k that the
    actuator applies at once: the delay and the lag act on u_k − c_k, and
    v_k is their output plus c_k (direct feedthrough). It is how a study's
    oracle cancels h(x_k) at the sample its input acts
    (:func:`~drake_deepmpc.closed_loop.build_closed_loop` connects it); no
    actuator of a robot has it.

    Args:
        time_step: Ts [s], the plant's sample.
        size: m, the number of inputs.
        delay: d >= 0 samples.
        lag: τ >= 0 [s] (0: none).
    """

    def __init__(self, time_step, size, delay=0, lag=0.0):
        super().__init__()
        require(
            isinstance(delay, int) and delay >= 0, "delay", delay, "an integer >= 0"
        )
        require(0 <= lag < math.inf, "lag", lag, "[0, inf)")
        self.delay, self.size = delay, size
        # 0·v_{k−1} + 1·w_k is w_k exactly: τ = 0 needs no branch of its own.
        self._a = math.exp(-time_step / lag) if lag > 0 else 0.0
        self._control = self.DeclareVectorInputPort("control", size)
        self._bypass = self.DeclareVectorInputPort("bypass_control", size)
        self.DeclareDiscreteState(BasicVector(np.zeros((delay + 1) * size)))
        self.DeclarePeriodicDiscreteUpdateEvent(time_step, 0.0, self._update)
        tickets = {self.xd_ticket(), self._bypass.ticket()}
        # With d >= 1, v_k is of past commands only: declaring no feedthrough
        # lets a controller that reads the plant's x_k sit in the same loop.
        if delay == 0:
            tickets.add(self._control.ticket())
        self.DeclareVectorOutputPort(
            "applied_control", size, self._calc, prerequisites_of_calc=tickets
        )

    def _bypassed(self, context):
        """c_k, or None when ``bypass_control`` is not connected."""
        if not self._bypass.HasValue(context):
            return None
        return self._bypass.Eval(context)

    def _filtered_command(self, context):
        """u_k − c_k, the part of the command the actuator delays and lags."""
        u, c = self._control.Eval(context), self._bypassed(context)
        return u if c is None else u - c

    def _filtered(self, context):
        """The memory [u_{k−d}, …, u_{k−1}, v_{k−1}] (of the filtered part)
        and that part's v_k at t_k, before sample k's update."""
        memory = context.get_discrete_state_vector().CopyToVector()
        if self.delay:
            w = memory[: self.size]
        else:
            w = self._filtered_command(context)
        return memory, self._a * memory[-self.size :] + (1.0 - self._a) * w

    def _calc(self, context, output):
        v = self._filtered(context)[1]
        c = self._bypassed(context)
        output.SetFromVector(v if c is None else v + c)

    def _update(self, context, discrete_state):
        memory, v = self._filtered(context)
        commands = memory[: -self.size]
        if self.delay:
            # u_{k−d} has been applied: u_k joins the end of the queue.
            u = self._filtered_command(context)
            commands = np.concatenate([commands[self.size :], u])
        discrete_state.set_value(np.concatenate([commands, v]))


class ActuatedPlant(Diagram):
    """A discrete plant driven through :class:`ActuatorDynamics`: at t_k it
    applies v_k, not the command u_k.

    .. pydrake_system::

        name: ActuatedPlant
        input_ports:
        - control
        - bypass_control (optional)
        output_ports:
        - state
        - disturbance

    ``control`` is the command, in the units of the plant's own
    ``control``, and ``bypass_control`` the actuator's (the part of it
    applied at once, for a study's oracle); ``state`` and ``disturbance``
    are the plant's.

    Args:
        plant: A discrete plant with ports ``control``, ``state`` and
            ``disturbance`` whose only discrete state is x_t, e.g. a
            :class:`~drake_deepmpc.world.plant.ControlAffinePlant`.
        actuator: An :class:`ActuatorDynamics` of the plant's sample and
            input size.
    """

    def __init__(self, plant, actuator):
        super().__init__()
        builder = DiagramBuilder()
        actuator = builder.AddNamedSystem("actuator_dynamics", actuator)
        plant = builder.AddNamedSystem("driven_plant", plant)
        builder.ExportInput(actuator.GetInputPort("control"), "control")
        builder.ExportInput(actuator.GetInputPort("bypass_control"), "bypass_control")
        builder.Connect(
            actuator.GetOutputPort("applied_control"), plant.GetInputPort("control")
        )
        builder.ExportOutput(plant.GetOutputPort("state"), "state")
        builder.ExportOutput(plant.GetOutputPort("disturbance"), "disturbance")
        builder.BuildInto(self)
        self._plant, self._actuator = plant, actuator

    def plant(self):
        """The driven plant."""
        return self._plant

    def actuator_dynamics(self):
        """The :class:`ActuatorDynamics`."""
        return self._actuator

    def set_state(self, root_context, x):
        """Sets the plant's x in ``root_context``, the context of the diagram
        this one is part of (or of this one); the actuator's memory stays.

        Args:
            root_context: The root diagram's context.
            x: The plant's state.
        """
        self._plant.GetMyMutableContextFromRoot(root_context).SetDiscreteState(x)
