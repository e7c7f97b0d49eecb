"""``make scenarios``: tube, Deep, observer and hybrid MPC on each of Drake's robots
shipped in ``drake_deepmpc/configs/`` (the model from the URDF/SDF, the
simulated plant the same MultibodyPlant in continuous time with its actuator
effects), at Algorithm 1's learning authority, or at the default one where
the config leaves it unset (the 100 Hz two-link arm, on
``ControllerConfig()``'s defaults). A benchmark: it prints a Markdown table
(and writes it with ``--write``), it asserts nothing.

For a scenario whose set-point changes, ``hold`` is the RMS of x_t − x^s
over its last :data:`HOLD_SAMPLES` samples, at the new set-point.

``step`` is one sample's wall time in the closed loop, which for these
continuous plants includes integrating the plant over the sample;
``controller`` is the controller alone, as on a robot: a fresh controller
of the same kind replays the run's measured states sample by sample (its
``state`` input fixed to x_k, its own Simulator advanced over the sample),
each sample starting at its time k·Ts on the wall clock, so no plant is
simulated and a training round runs beside the samples of its window; ``solve`` is the tracking MPC's own time
(``MpcDiagnostics.solve_time_ms``).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator

from drake_deepmpc.config import replace
from drake_deepmpc.controllers import CONTROLLERS
from drake_deepmpc.experiments.config import SCENARIOS, load_config
from drake_deepmpc.experiments.paper import run_experiment, with_algorithm1_report
from drake_deepmpc.systems.constraint_monitor import ConstraintDiagnostics
from drake_deepmpc.systems.feature_trainer import TrainingDiagnostics
from drake_deepmpc.systems.tracking_mpc import MpcDiagnostics
from drake_deepmpc.world.setpoint_schedule import SetpointSchedule

HEADER = (
    "| scenario | controller | tracking RMS | final error | u min / max [box] "
    "| samples outside X / U | step ms p50 / p99 / max "
    "| controller ms p50 / p99 / max | solve ms p50 | deadline misses loop / alone "
    "| MPC failures |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|"
)


def controller_step_ms(name, model, config, result):
    """Each sample's wall time of controller ``name`` alone, replaying the
    measured states of ``result`` and the set-point change of ``config``
    (see the module docstring)."""
    controller_config = config.controller
    schedule = SetpointSchedule(model.state_setpoint, config.targets)
    controller = CONTROLLERS[name](
        model,
        controller_config,
        reference_plan=result.reference_plan,
        continuous_plant=True,
    )
    context = controller.CreateDefaultContext()
    state = controller.get_input_port_state()
    state.FixValue(context, result.log.states[0])
    simulator = Simulator(controller, context)
    simulator.Initialize()
    Ts = model.time_step
    step_ms = []
    begin = time.perf_counter()
    for k, x in enumerate(result.log.states[:-1]):
        # Paced at the wall clock, as on a robot: a training round has its
        # real window, not a replay's catch-up.
        time.sleep(max(0.0, begin + k * Ts - time.perf_counter()))
        start = time.perf_counter()
        state.FixValue(context, x)
        setpoint = schedule.setpoint_at(k * Ts)
        if k == 0 or np.any(setpoint != schedule.setpoint_at((k - 1) * Ts)):
            controller.get_input_port_target().FixValue(context, setpoint)
        simulator.AdvanceTo((k + 0.5) * Ts)
        step_ms.append(1e3 * (time.perf_counter() - start))
    return np.array(step_ms)


def _input_range(control, model):
    """u's smallest and largest entry over the run, and U's (a thrust box
    shows that u stayed >= 0)."""
    return (
        f"{control.min():.2f} / {control.max():.2f} "
        f"[{model.input_lower.min():g}, {model.input_upper.max():g}]"
    )


def _handover_note(log, learning):
    """Deep MPC's closed-loop samples that start a training round (T_k) and
    that receive one (t_j), against the others' median."""
    released = TrainingDiagnostics(log["training_diagnostics"].T).released
    step_ms = np.asarray(log.step_ms)
    received = np.flatnonzero(np.diff(released, prepend=0) > 0)
    starts = np.arange(learning.training_period, step_ms.size, learning.training_period)
    others = np.setdiff1d(np.arange(step_ms.size), np.concatenate([received, starts]))

    def most(samples):  # a run shorter than a round's window has none
        return f"{step_ms[samples].max():.2f} ms" if samples.size else "none"

    return (
        f"Deep MPC's samples at T_k max {most(starts)}, at t_j max "
        f"{most(received)} ({received.size} hand-overs), the others' "
        f"median {np.median(step_ms[others]):.2f} ms"
    )


def _p50_p99_max(values):
    return " / ".join(f"{v:.2f}" for v in np.percentile(values, [50, 99, 100]))


#: The samples at the end of a run whose error to the last set-point is its
#: hold error: on the arm its re-plan switches in 40 samples after the change
#: and its reference reaches x^s N_ref = 100 samples later, 59 before the end.
HOLD_SAMPLES = 25


def hold_error(config, log):
    """The RMS of x_t − x^s over the run's last :data:`HOLD_SAMPLES` samples,
    x^s the set-point it ends at."""
    setpoint = log["target"][-1] if "target" in log.signals else None
    if setpoint is None:
        setpoint = config.model.state_setpoint
    errors = log.states[-HOLD_SAMPLES:] - np.asarray(setpoint)
    return float(np.sqrt(np.mean(np.sum(errors**2, axis=1))))


def scenario_rows(name, steps=None):
    """The table rows of scenario ``name`` and its Algorithm 1 line."""
    config, w_max = load_config(name), None
    model = config.model.make_model()
    if config.controller.learning_authority is None:
        config = replace(config, controller=config.controller.resolved(model))
    else:
        config, report = with_algorithm1_report(config, model)
        w_max = report.w_max
    if steps is not None:
        config = replace(config, steps=steps)
    results = run_experiment(config)
    rows = []
    for controller, result in results.items():
        m, log = result.metrics, result.log
        monitor = ConstraintDiagnostics(log["constraint_diagnostics"][-1])
        solve = MpcDiagnostics(log["mpc_diagnostics"].T).solve_time_ms
        alone = controller_step_ms(controller, model, config, result)
        deadline = config.deadline or model.time_step
        rows.append(
            f"| {name} | {controller} | {m['tracking_rms']:.4f} "
            f"| {m['final_error']:.4f} | {_input_range(log['control'], model)} "
            f"| {int(monitor.state_violations)} / {int(monitor.input_violations)} "
            f"| {m['controller_step_ms_median']:.2f} / "
            f"{m['controller_step_ms_p99']:.2f} / {m['controller_step_ms_max']:.2f} "
            f"| {_p50_p99_max(alone)} | {np.median(solve):.2f} "
            f"| {m['deadline_misses']} / {int(np.sum(alone > 1e3 * deadline))} "
            f"| {m['mpc_failures']} |"
        )
    handover = _handover_note(results["deep"].log, config.controller.learning)
    ua_max = config.controller.learning_authority
    authority = (
        f"the default u^a_max = {ua_max:.4f}"
        if w_max is None
        else f"Algorithm 1: w_max = {w_max:.4f}, u^a_max = {ua_max:.4f}"
    )
    tracking = _ratios(results, lambda r: r.metrics["tracking_rms"])
    note = (
        f"{name}: {config.steps} samples of Ts = {model.time_step} s; {authority} "
        f"(u_max = {model.u_max:g}); tracking / tube's: {tracking}"
    )
    if config.targets:
        hold = _ratios(results, lambda r: hold_error(config, r.log))
        tube = hold_error(config, results["tube"].log)
        note += (
            f"; the set-point changes at {config.targets[0].time:g} s: "
            f"hold error (last {HOLD_SAMPLES} samples) tube {tube:.4f}, / tube's: "
            f"{hold}"
        )
    note += f"; {handover}"
    return rows, note


def _ratios(results, value):
    """``value`` of each controller but tube over tube's, as text."""
    tube = value(results["tube"])
    return ", ".join(
        f"{name} {value(result) / tube:.3f}"
        for name, result in results.items()
        if name != "tube"
    )


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, help="override each scenario's T")
    parser.add_argument("--write", metavar="FILE", help="write the Markdown table")
    args = parser.parse_args()
    rows, notes = [], []
    for name in SCENARIOS:
        scenario, note = scenario_rows(name, args.steps)
        rows += scenario
        notes.append(note)
    text = "\n".join([HEADER, *rows, "", *(f"- {n}" for n in notes)]) + "\n"
    print(text)
    if args.write:
        Path(args.write).write_text(text)


if __name__ == "__main__":
    main()
