"""The closed loop: a plant, a controller block and loggers, run by the
`Simulator`."""

from __future__ import annotations

import sys
from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus, PortDataType
from pydrake.systems.primitives import LogVectorOutput
from tqdm import tqdm

from drake_deepmpc.systems.plant import ControlAffinePlant

# Previews of the whole horizon that no metric or figure reads; logging them
# would store N+1 points per sample. (``state_reference`` is logged: its first
# N-vector is x^r_t.)
_NOT_LOGGED = ("predicted_states", "input_reference")


@dataclass
class ClosedLoop:
    """A built closed-loop diagram and handles to its parts."""

    diagram: object
    plant: ControlAffinePlant
    controller: object
    loggers: dict = field(default_factory=dict)
    time_step: float = 0.0


def build_closed_loop(model, controller, plant=None):
    """Wires ``controller`` (ports ``state`` → ``control``) to a plant and
    logs, once per sample, x (``state``), u (``control``), h
    (``disturbance``) and every vector output of the controller (x^r, u^m,
    MPC and learning diagnostics …) but the predicted trajectory and input
    preview. A controller without a name is named "controller".

    Args:
        model: The model; the plant is ``ControlAffinePlant(model)`` unless
            ``plant`` is given.
        controller: A controller `Diagram`, e.g. from
            :func:`~drake_deepmpc.controllers.build_tube_mpc_controller`.
        plant: Optional plant `System` with input ``control`` and outputs
            ``state`` and ``disturbance``.
    """
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("plant", plant or ControlAffinePlant(model))
    if not controller.get_name():
        controller.set_name("controller")
    controller = builder.AddSystem(controller)
    builder.Connect(plant.GetOutputPort("state"), controller.GetInputPort("state"))
    builder.Connect(controller.GetOutputPort("control"), plant.GetInputPort("control"))
    Ts = model.time_step
    loggers = {
        "state": LogVectorOutput(plant.GetOutputPort("state"), builder, Ts),
        "disturbance": LogVectorOutput(plant.GetOutputPort("disturbance"), builder, Ts),
    }
    for i in range(controller.num_output_ports()):
        port = controller.get_output_port(i)
        vector = port.get_data_type() == PortDataType.kVectorValued
        if vector and port.get_name() not in _NOT_LOGGED:
            loggers[port.get_name()] = LogVectorOutput(port, builder, Ts)
    for name, logger in loggers.items():
        logger.set_name(f"log_{name}")
    diagram = builder.Build()
    diagram.set_name("closed_loop")
    return ClosedLoop(diagram, plant, controller, loggers, Ts)


@dataclass
class SimulationLog:
    """Samples t = 0..T−1 of every logged signal, plus the final state x_T.

    ``signals[name]`` is a (T, size) array; ``states`` is (T+1, n);
    ``context`` is the root context at the end of the run.
    """

    times: np.ndarray
    states: np.ndarray
    signals: dict
    context: object = None

    def __getitem__(self, name):
        return self.signals[name]

    def save(self, path):
        """Writes the log as an ``.npz`` file (times, states, every signal)."""
        np.savez(path, times=self.times, states=self.states, **self.signals)


def simulate(
    loop: ClosedLoop, steps: int, context=None, progress=None
) -> SimulationLog:
    """Runs ``steps`` samples with the `Simulator` from ``context`` (a fresh
    default context if None) and returns the logs.

    Args:
        progress: A label; if given, the Simulator's monitor draws a progress
            bar on stderr when it is a terminal.
    """
    if context is None:
        context = loop.diagram.CreateDefaultContext()
    simulator = Simulator(loop.diagram, context)
    bar = None
    if progress is not None:
        bar = ProgressBar(progress, steps, loop.time_step)
        simulator.set_monitor(bar)
    simulator.Initialize()
    # Stop half a sample after the last update: samples 0..T−1 are logged and
    # the plant holds x_T, whatever the rounding of T·Ts.
    simulator.AdvanceTo((steps - 0.5) * loop.time_step)
    if bar is not None:
        bar.close()
    signals = {}
    times = None
    for name, logger in loop.loggers.items():
        log = logger.FindLog(context)
        times = log.sample_times()
        signals[name] = log.data().T.copy()
    if signals["state"].shape[0] != steps:
        raise RuntimeError(
            f"expected {steps} logged samples, got {signals['state'].shape[0]}"
        )
    plant_context = loop.plant.GetMyContextFromRoot(context)
    final = loop.plant.GetOutputPort("state").Eval(plant_context).copy()
    states = np.vstack([signals.pop("state"), final])
    return SimulationLog(times.copy(), states, signals, context)


class ProgressBar:
    """A Simulator monitor that advances a `tqdm` bar ``label: t/T samples``
    (drawn only when ``file``, by default stderr, is a terminal)."""

    def __init__(self, label, steps, time_step, file=None):
        self.time_step = time_step
        self.bar = tqdm(
            total=steps,
            desc=label,
            unit="sample",
            file=file or sys.stderr,
            disable=None,
            leave=True,
        )

    def __call__(self, context):
        step = min(int(context.get_time() / self.time_step + 0.5) + 1, self.bar.total)
        if step > self.bar.n:
            self.bar.update(step - self.bar.n)
        return EventStatus.Succeeded()

    def close(self):
        """Ends the bar's line."""
        self.bar.close()
