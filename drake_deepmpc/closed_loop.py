"""The closed loop: a plant, a controller block and loggers, run by the
`Simulator`."""

from __future__ import annotations

import sys
import time
import warnings
from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.analysis import InitializeParams, Simulator
from pydrake.systems.framework import DiagramBuilder, PortDataType, System
from pydrake.systems.primitives import Gain, LogVectorOutput
from tqdm import tqdm

from drake_deepmpc.optimization.backends import shorthand
from drake_deepmpc.systems.adaptive_output_layer import (
    UnboundedFeaturesWarning,
    unbounded_features_warning,
)
from drake_deepmpc.systems.reference_governor import (
    GovernorDiagnostics,
    RefusedTargetWarning,
    refused_targets_warning,
)
from drake_deepmpc.world.actuator_dynamics import ActuatedPlant
from drake_deepmpc.world.plant import ControlAffinePlant
from drake_deepmpc.world.setpoint_schedule import SetpointSchedule

# Previews of the whole horizon that no metric or figure reads; logging them
# would store N+1 points per sample. (``state_reference`` is logged: its first
# N-vector is x^r_t.)
_NOT_LOGGED = ("predicted_states", "input_reference")


class DeadlineWarning(UserWarning):
    """Some samples of a run took longer than their deadline."""


@dataclass
class ClosedLoop:
    """A built closed-loop diagram and handles to its parts."""

    diagram: object
    plant: ControlAffinePlant
    controller: object
    loggers: dict = field(default_factory=dict)
    time_step: float = 0.0


def build_closed_loop(
    model, controller, plant=None, sensor=None, targets=None, logged_outputs=None
):
    """Wires ``controller`` (ports ``state`` → ``control``) to a plant and
    logs, once per sample, x (``state``), u (``control``: u_t in the model's
    units, though the plant gets τ = S u_t), h (``disturbance``) and the
    vector outputs of the controller ``logged_outputs`` names (by default
    every one but the predicted trajectory and input preview: x^r, u^m, MPC,
    constraint and learning diagnostics …). A controller without a name is
    named "controller".

    Args:
        model: The model; the plant is ``ControlAffinePlant(model)`` unless
            ``plant`` is given.
        controller: A controller `Diagram`, e.g. from
            :func:`~drake_deepmpc.controllers.build_tube_mpc_controller`.
        plant: Optional plant `System` with input ``control`` and outputs
            ``state`` and ``disturbance``. A continuous one (no sample of its
            own) needs a controller built with ``continuous_plant=True``,
            whose ``control_sample`` (u_k at t_k) is then logged as
            ``control``.
        sensor: Optional `System` between the plant and the controller
            (input ``state``, output ``measured_state``, e.g. a
            :class:`~drake_deepmpc.world.noisy_sensor.NoisySensor`); its
            output is logged as ``measured_state``. ``state`` stays the true
            x_t.
        targets: Optional set-points for the controller's ``target`` input:
            a list of (time [s], x^s) pairs (or
            :class:`~drake_deepmpc.world.setpoint_schedule.TargetChange`
            entries), which a
            :class:`~drake_deepmpc.world.setpoint_schedule.SetpointSchedule`
            starting at ``model.state_setpoint`` plays, or any `System` with
            an output ``target`` (e.g. an
            :class:`~drake_deepmpc.world.alternating_target.AlternatingTarget`).
            Its output is logged as ``target``. The governor reads a change at
            the first sample at or after its time and switches to the new
            plan ``governor.replan_delay`` + 1 samples later.
        logged_outputs: The names of the controller's vector outputs to log
            (``state``, ``control``, ``disturbance`` and, where the loop has
            them, ``target`` and ``measured_state`` are logged whatever it
            names), or None for every one but the predicted trajectory and
            input preview. An output that only its logger reads, a
            diagnostic, is computed every sample for that logger: leave out
            the ones a run does not read to make its samples cheaper
            (:func:`simulate` warns of features beyond ±1 only from a logged
            ``learning_diagnostics``).

    Raises:
        ValueError: for a ``targets`` entry with a bad time or size (see
            :class:`~drake_deepmpc.world.setpoint_schedule.SetpointSchedule`),
            or a ``logged_outputs`` name that is not a vector output of
            ``controller``.
    """
    if not controller.get_name():
        controller.set_name("controller")
    logged = _logged_names(controller, logged_outputs)
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("plant", plant or ControlAffinePlant(model))
    controller = builder.AddSystem(controller)
    measured = plant.GetOutputPort("state")
    if sensor is not None:
        sensor = builder.AddNamedSystem("sensor", sensor)
        builder.Connect(measured, sensor.GetInputPort("state"))
        measured = sensor.GetOutputPort("measured_state")
    builder.Connect(measured, controller.GetInputPort("state"))
    if controller.HasInputPort("disturbance"):  # an oracle reads the truth
        builder.Connect(
            plant.GetOutputPort("disturbance"), controller.GetInputPort("disturbance")
        )
        if plant.HasInputPort("bypass_control"):
            # It cancels h(x_k) at the sample k its input acts: its u^a
            # passes no actuator delay or lag (u^m does).
            builder.Connect(
                _in_actuator_units(
                    builder, model, controller.GetOutputPort("learning_control")
                ),
                plant.GetInputPort("bypass_control"),
            )
    builder.Connect(controller.GetOutputPort("control"), plant.GetInputPort("control"))
    Ts = model.time_step
    loggers = {
        "state": LogVectorOutput(plant.GetOutputPort("state"), builder, Ts),
        "disturbance": LogVectorOutput(plant.GetOutputPort("disturbance"), builder, Ts),
    }
    if targets is not None:
        if not isinstance(targets, System):
            targets = SetpointSchedule(model.state_setpoint, targets)
        source = builder.AddNamedSystem("targets", targets).GetOutputPort("target")
        builder.Connect(source, controller.GetInputPort("target"))
        loggers["target"] = LogVectorOutput(source, builder, Ts)
    if sensor is not None:
        loggers["measured_state"] = LogVectorOutput(measured, builder, Ts)
    loggers["control"] = LogVectorOutput(
        _logged_control(builder, model, controller), builder, Ts
    )
    for name in logged:
        loggers[name] = LogVectorOutput(controller.GetOutputPort(name), builder, Ts)
    for name, logger in loggers.items():
        logger.set_name(f"log_{name}")
    diagram = builder.Build()
    diagram.set_name("closed_loop")
    return ClosedLoop(diagram, plant, controller, loggers, Ts)


def _logged_names(controller, logged_outputs):
    """The controller outputs logged besides ``control``, in port order;
    ValueError for a name that is not one of its vector outputs."""
    ports = map(controller.get_output_port, range(controller.num_output_ports()))
    vectors = [
        port.get_name()
        for port in ports
        if port.get_data_type() == PortDataType.kVectorValued
    ]
    others = [name for name in vectors if name not in ("control", "control_sample")]
    if logged_outputs is None:
        return [name for name in others if name not in _NOT_LOGGED]
    if isinstance(logged_outputs, str):
        logged_outputs = [logged_outputs]
    unknown = [name for name in logged_outputs if name not in vectors]
    if unknown:
        raise ValueError(
            f"logged_outputs={list(logged_outputs)!r} names {unknown!r}, which "
            f"{controller.get_name()} does not output as a vector; allowed: {vectors}"
        )
    return [name for name in others if name in logged_outputs]


def _in_actuator_units(builder, model, port):
    """τ = S ``port`` (the port itself when S = 1)."""
    scale = np.asarray(model.actuation_scale, dtype=float)
    if np.all(scale == 1.0):
        return port
    gain = builder.AddNamedSystem("oracle_actuation_scale", Gain(scale))
    builder.Connect(port, gain.get_input_port())
    return gain.get_output_port()


def _logged_control(builder, model, controller):
    """The port whose value at t_k is u_k in the model's units, what the
    metrics and Algorithm 1 read."""
    if controller.HasOutputPort("control_sample"):
        # A held ``control`` still shows u_{k−1} when the loggers publish at
        # t_k (before the hold's update): log the u_k it is about to hold.
        control = controller.GetOutputPort("control_sample")
    else:
        control = controller.GetOutputPort("control")
    scale = np.asarray(model.actuation_scale, dtype=float)
    if np.any(scale != 1.0):  # the controller outputs τ = S u
        to_model = builder.AddNamedSystem("control_in_model_units", Gain(1.0 / scale))
        builder.Connect(control, to_model.get_input_port())
        control = to_model.get_output_port()
    return control


def is_continuous(plant) -> bool:
    """Whether ``plant`` (a `System`, or None for eq. (1)'s discrete plant)
    has continuous state: its controller then needs ``continuous_plant=True``.

    Args:
        plant: The plant `System` of :func:`build_closed_loop`, or None.
    """
    return plant is not None and plant.num_continuous_states() > 0


def set_initial_state(loop: ClosedLoop, context, x0):
    """Sets the plant's x_0 in ``context`` (the loop's): the discrete state of
    a :class:`ControlAffinePlant`, the continuous state of a continuous plant
    (e.g. a :class:`~drake_deepmpc.world.multibody_robot.MultibodyRobot`,
    whose only continuous state is [q; v]), the driven plant's state of an
    :class:`~drake_deepmpc.world.actuator_dynamics.ActuatedPlant`.

    Args:
        loop: The :class:`ClosedLoop` of :func:`build_closed_loop`.
        context: The root context of ``loop.diagram``, written.
        x0: The plant's initial state x_0, (n,).
    """
    plant_context = loop.plant.GetMyMutableContextFromRoot(context)
    if plant_context.num_continuous_states():
        plant_context.SetContinuousState(x0)
    elif isinstance(loop.plant, ActuatedPlant):
        # Its actuator's memory is discrete state too: x_0 is only part of it.
        loop.plant.set_state(context, x0)
    else:
        plant_context.SetDiscreteState(x0)


@dataclass
class SimulationLog:
    """Samples t = 0..T−1 of every logged signal, plus the final state x_T.

    ``signals[name]`` is a (T, size) array; ``states`` is (T+1, n);
    ``context`` is the root context at the end of the run. ``step_ms`` (T,)
    is each sample's computation time and ``training_wait_ms`` (T,) the time
    it waited for a training round to be handed over (see :func:`simulate`;
    its waits for a background re-plan are the growth of
    ``governor_diagnostics``' ``replan_wait_ms``).
    """

    times: np.ndarray
    states: np.ndarray
    signals: dict
    context: object = None
    step_ms: np.ndarray = None
    training_wait_ms: np.ndarray = None

    def __getitem__(self, name):
        return self.signals[name]

    @property
    def inputs(self):
        """u_0..u_{T−1}, (T, m): the ``control`` signal."""
        return self.signals["control"]

    def save(self, path):
        """Writes the log as an ``.npz`` file (times, states, every signal,
        the step times).

        Args:
            path: The file written (`numpy.savez` adds ``.npz`` when missing).
        """
        np.savez(
            path,
            times=self.times,
            states=self.states,
            step_ms=self.step_ms,
            training_wait_ms=self.training_wait_ms,
            **self.signals,
        )


def simulate(
    loop: ClosedLoop,
    steps: int,
    context=None,
    progress=None,
    realtime=False,
    deadline=None,
) -> SimulationLog:
    """Runs ``steps`` samples with the `Simulator` from ``context`` (a fresh
    default context if None) and returns the logs.

    The Simulator advances one sample at a time: the call that crosses t_k
    computes u_k and the bookkeeping of sample k (training at T_k in
    synchronous mode), what a controller on a robot does in that sample; its
    wall time less any wait for a background training round to be handed
    over (``training_wait_ms``) or for a background re-plan at its switch
    sample is ``step_ms``. A run whose reference governor refused targets
    (or overran a background re-plan's window) ends with a
    :class:`~drake_deepmpc.systems.reference_governor.RefusedTargetWarning`
    naming how many and why; one whose learned features left [−1, 1] with an
    :class:`~drake_deepmpc.systems.adaptive_output_layer.UnboundedFeaturesWarning`
    naming the samples; one whose samples overran ``deadline`` with a
    :class:`DeadlineWarning` naming the misses and what makes a sample
    faster.

    Args:
        loop: The :class:`ClosedLoop` of :func:`build_closed_loop`.
        steps: T, the number of samples run.
        context: The root context of ``loop.diagram`` to run from (e.g. one
            :func:`set_initial_state` wrote), or None for a fresh default
            one.
        progress: A label; if given, a progress bar is drawn on stderr when it
            is a terminal.
        realtime: Pace the samples at the wall clock, as a loop on a robot
            runs: sample k starts k·Ts after sample 0 (or as soon as the one
            before it ends, when that overran), and a background training
            round has the time in between.
        deadline: The budget [s] of a sample's computation (None: Ts).

    Returns:
        The :class:`SimulationLog` of samples 0..T−1 and x_T.

    Raises:
        RuntimeError: the loggers did not record one entry per sample.
    """
    if context is None:
        context = loop.diagram.CreateDefaultContext()
    simulator = Simulator(loop.diagram, context)
    bar = None if progress is None else ProgressBar(progress, steps)
    trainer = getattr(loop.controller, "trainer", None)
    waits = TrainingWaits(trainer() if trainer else None, context)
    governor = getattr(loop.controller, "governor", None)
    replans = ReplanWaits(governor() if governor else None, context)
    simulator.Initialize()
    Ts = loop.time_step
    step_ms, wait_ms = np.zeros(steps), np.zeros(steps)
    origin = time.perf_counter()
    for k in range(steps):
        if realtime:
            time.sleep(max(0.0, origin + k * Ts - time.perf_counter()))
        # Read before the clock starts: the reads are the measurement's, not
        # the sample's.
        waited, replan_waited = waits.total(), replans.total()
        start = time.perf_counter()
        # Half a sample past t_k: sample k's outputs and updates are done and
        # the plant holds x_{k+1}, whatever the rounding of k·Ts.
        simulator.AdvanceTo((k + 0.5) * Ts)
        elapsed = time.perf_counter() - start
        wait_ms[k] = 1e3 * (waits.total() - waited)
        step_ms[k] = 1e3 * (elapsed - replans.total() + replan_waited) - wait_ms[k]
        if bar is not None:
            bar.update()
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
    final_context = context
    if loop.diagram.num_continuous_states():
        # A continuous plant's x_T is x(T·Ts), not x((T − 1/2)·Ts) where the
        # loop stopped: advance a copy, so that the run's context and logs
        # keep samples 0..T−1. u_{T−1} is held until T·Ts, whose updates do
        # not run; the governor's initialization must not run again either.
        final_context = context.Clone()
        finish = Simulator(loop.diagram, final_context)
        finish.Initialize(InitializeParams(suppress_initialization_events=True))
        finish.AdvanceTo(steps * Ts)
    plant_context = loop.plant.GetMyContextFromRoot(final_context)
    final = loop.plant.GetOutputPort("state").Eval(plant_context).copy()
    states = np.vstack([signals.pop("state"), final])
    if replans.governor is not None:
        warning = refused_targets_warning(
            loop.controller.get_name(), replans.diagnostics(), Ts
        )
        if warning is not None:
            warnings.warn(warning, RefusedTargetWarning, stacklevel=2)
    if "learning_diagnostics" in signals:
        warning = unbounded_features_warning(
            loop.controller.get_name(), signals["learning_diagnostics"]
        )
        if warning is not None:
            warnings.warn(warning, UnboundedFeaturesWarning, stacklevel=2)
    log = SimulationLog(times.copy(), states, signals, context, step_ms, wait_ms)
    warning = deadline_warning(loop.controller, log, deadline or Ts)
    if warning is not None:
        warnings.warn(warning, DeadlineWarning, stacklevel=2)
    return log


def deadline_warning(controller, log, deadline):
    """A warning when some sample of ``controller``'s run took longer than
    ``deadline`` [s] (``log.step_ms``, hand-over waits excluded), or None.

    It names the misses, the measured p99 and maximum, and what makes a
    sample faster for this controller (its MPC's solver and model
    derivatives, its training worker, the outputs logged).

    Args:
        controller: The run's controller (a built controller Diagram; its
            ``mpc`` and ``trainer`` accessors, where it has them, name the
            fixes).
        log: The run's :class:`SimulationLog`.
        deadline: The budget [s] of a sample's computation.

    Returns:
        The warning's message, or None when no sample missed.
    """
    step_ms = np.asarray(log.step_ms)
    budget_ms = 1e3 * deadline
    misses = int(np.sum(step_ms > budget_ms))
    if misses == 0:
        return None
    mpc = controller.mpc() if hasattr(controller, "mpc") else None
    solver = shorthand(mpc.backend) if mpc is not None else None
    fixes = []
    if mpc is not None and solver != "daqp":
        fixes.append("mpc.solver: daqp (one condensed QP a sample)")
    if mpc is not None and mpc.model.derivatives == "autodiff":
        fixes.append(
            "derivatives that compile: the model's f and g traced symbolically "
            "(no Python if/min/max on the state), or jacobians: null for a Drake model"
        )
    trainer = controller.trainer() if hasattr(controller, "trainer") else None
    if trainer is not None and trainer.learning.training_worker == "thread":
        fixes.append(
            "learning.training_worker: process (a round then shares no "
            "interpreter with the loop)"
        )
    logged = [
        name
        for name in log.signals
        if name != "control" and controller.HasOutputPort(name)
    ]
    if logged:
        fixes.append(
            f"build_closed_loop(..., logged_outputs=[...]) naming only the "
            f"outputs the run reads (it logs {len(logged)}, each computed every "
            "sample for its logger)"
        )
    fixes.append("a longer deadline")
    late = np.flatnonzero(step_ms > budget_ms)
    return (
        f"{misses} of {step_ms.size} samples of {controller.get_name()} missed "
        f"their {budget_ms:g} ms deadline (p99 {np.percentile(step_ms, 99):.1f} "
        f"ms, max {step_ms.max():.1f} ms"
        + (f", solver {solver}" if solver else "")
        + f"; at {late_sample_kinds(trainer, log, late)}). To fix it: "
        + "; ".join(fixes)
        + "."
    )


class TrainingWaits:
    """How long a Deep MPC controller's hand-overs of training rounds have
    blocked so far, read from the trainer's state in the root context.

    Args:
        trainer: The controller's
            :class:`~drake_deepmpc.systems.feature_trainer.FeatureTrainer`,
            or None.
        root_context: The root context of the run's diagram.
    """

    def __init__(self, trainer, root_context):
        self.trainer, self.root_context = trainer, root_context

    def total(self):
        """The seconds blocked so far (0 without a trainer)."""
        if self.trainer is None:
            return 0.0
        context = self.trainer.GetMyContextFromRoot(self.root_context)
        return self.trainer.trainer_state(context).wait_so_far()


class ReplanWaits:
    """How long a controller's reference governor has waited at switch
    samples for its background re-plans so far, read from its state in the
    root context.

    Args:
        governor: The controller's
            :class:`~drake_deepmpc.systems.reference_governor.ReferenceGovernor`,
            or None.
        root_context: The root context of the run's diagram.
    """

    def __init__(self, governor, root_context):
        self.governor, self.root_context = governor, root_context

    def diagnostics(self):
        """The governor's :data:`GovernorDiagnostics` now."""
        return self.governor.diagnostics(
            self.governor.GetMyContextFromRoot(self.root_context)
        )

    def total(self):
        """The seconds blocked so far (0 without a re-planning governor)."""
        if self.governor is None:
            return 0.0
        return 1e-3 * float(self.diagnostics().replan_wait_ms)


class ProgressBar:
    """A `tqdm` bar ``label: k/T samples`` on ``file`` (default stderr), drawn
    only when that is a terminal.

    Args:
        label: The bar's description.
        steps: T, the samples the bar counts to.
        file: The stream drawn on, or None for stderr.
    """

    def __init__(self, label, steps, file=None):
        self.bar = tqdm(
            total=steps,
            desc=label,
            unit="sample",
            file=file or sys.stderr,
            disable=None,
            leave=True,
        )

    def update(self):
        """One more sample done."""
        self.bar.update(1)

    def close(self):
        """Ends the bar's line."""
        self.bar.close()


def late_sample_kinds(trainer, log, late):
    """The late samples ``late`` by what else they did: start a training
    round (T_k), receive one (t_j), switch to a re-plan, or none of these.

    Args:
        trainer: The controller's ``FeatureTrainer``, or None.
        log: The run's :class:`SimulationLog`.
        late: The indices of the samples that missed their deadline.

    Returns:
        Text such as "a round's start T_k [20, 40]; other samples [3]".
    """
    switches = set()
    if "governor_diagnostics" in log.signals:
        plan_start = GovernorDiagnostics(log["governor_diagnostics"].T).plan_start
        switches = set(np.flatnonzero(np.diff(plan_start, prepend=plan_start[0])))
    kinds = {}
    for k in map(int, late):
        kind = "other samples"
        if trainer is not None:
            period = trainer.learning.training_period
            delay = trainer.learning.transfer_delay
            if k >= period and k % period == 0:
                kind = "a round's start T_k"
            elif k - delay >= period and (k - delay) % period == 0:
                kind = "a hand-over t_j"
        if kind == "other samples" and k in switches:
            kind = "a re-plan's switch"
        kinds.setdefault(kind, []).append(k)
    return "; ".join(
        f"{kind} {samples[:5]}" + ("…" if len(samples) > 5 else "")
        for kind, samples in kinds.items()
    )
