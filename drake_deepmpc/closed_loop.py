"""The closed loop: a plant, a controller block and loggers, run by the
`Simulator`."""

from __future__ import annotations

import sys
from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus
from pydrake.systems.primitives import LogVectorOutput

from drake_deepmpc.systems.plant import ControlAffinePlant

# Controller outputs too large to log every sample by default.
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
    (``disturbance``) and every controller output (x^r, u^m, MPC and
    learning diagnostics …) but the predicted trajectory and input preview.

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
    controller = builder.AddNamedSystem(controller.get_name(), controller)
    builder.Connect(plant.GetOutputPort("state"), controller.GetInputPort("state"))
    builder.Connect(controller.GetOutputPort("control"), plant.GetInputPort("control"))
    Ts = model.time_step
    loggers = {
        "state": LogVectorOutput(plant.GetOutputPort("state"), builder, Ts),
        "disturbance": LogVectorOutput(plant.GetOutputPort("disturbance"), builder, Ts),
    }
    for i in range(controller.num_output_ports()):
        port = controller.get_output_port(i)
        if port.get_name() not in _NOT_LOGGED:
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
        progress: A label; if given, a progress bar on stderr is drawn by the
            Simulator's monitor.
    """
    if context is None:
        context = loop.diagram.CreateDefaultContext()
    simulator = Simulator(loop.diagram, context)
    if progress is not None:
        simulator.set_monitor(ProgressBar(progress, steps, loop.time_step))
    simulator.Initialize()
    # Stop half a sample after the last update: samples 0..T−1 are logged and
    # the plant holds x_T, whatever the rounding of T·Ts.
    simulator.AdvanceTo((steps - 0.5) * loop.time_step)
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
    if progress is not None:
        sys.stderr.write("\n")
    plant_context = loop.plant.GetMyContextFromRoot(context)
    final = loop.plant.GetOutputPort("state").Eval(plant_context).copy()
    states = np.vstack([signals.pop("state"), final])
    return SimulationLog(times.copy(), states, signals, context)


class ProgressBar:
    """A Simulator monitor that draws ``label [####....] t/T`` on stderr."""

    def __init__(self, label, steps, time_step, width=30):
        self.label, self.steps, self.time_step, self.width = (
            label,
            steps,
            time_step,
            width,
        )
        self._shown = -1

    def __call__(self, context):
        step = min(int(context.get_time() / self.time_step + 0.5) + 1, self.steps)
        if step != self._shown:
            self._shown = step
            filled = self.width * step // self.steps
            bar = "#" * filled + "." * (self.width - filled)
            sys.stderr.write(f"\r{self.label:>6} [{bar}] {step}/{self.steps}")
            sys.stderr.flush()
        return EventStatus.Succeeded()
