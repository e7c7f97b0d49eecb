"""``python benchmarks/replan.py``: what a target change costs the loop, with
the re-plan in a worker thread and in a worker process
(``governor.replan_worker``). A benchmark: it prints a Markdown table, it
asserts nothing.

The paper's skid-steer under Deep MPC (u^a_max = 3, the MPC solved by
Clarabel), paced at the wall clock (``simulate(realtime=True)``), as on a
robot: at sample 130 the robot rests at x^s and the target moves 0.1 m
across the lane, so the re-plan falls back to SNOPT (the SQP's first QP is
infeasible at rest), ≈ 1.3 s; it switches in at 130 + 1 +
``governor.replan_delay``. Each run's step times (``SimulationLog.step_ms``)
from the change to the switch, and of the whole run.
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from drake_deepmpc.closed_loop import ClosedLoop, simulate
from drake_deepmpc.config import REPLAN_WORKERS, TRAINING_WORKERS, replace
from drake_deepmpc.controllers import build_deep_mpc_controller
from drake_deepmpc.experiments.config import load_config, make_skid_steer
from drake_deepmpc.systems.reference_governor import GovernorDiagnostics
from drake_deepmpc.world.alternating_target import AlternatingTarget
from drake_deepmpc.world.plant import ControlAffinePlant

CHANGE, SAMPLES = 130, 200


def loop(model, controller_config):
    """The closed loop whose target changes at sample ``CHANGE``."""
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("plant", ControlAffinePlant(model))
    controller = builder.AddSystem(
        build_deep_mpc_controller(model, controller_config, name="deep_mpc")
    )
    offset = np.zeros(model.num_states)
    offset[1] = 0.1
    target = builder.AddSystem(AlternatingTarget(model, offset, CHANGE))
    builder.Connect(plant.GetOutputPort("state"), controller.get_input_port_state())
    builder.Connect(target.get_output_port(), controller.get_input_port_target())
    builder.Connect(controller.get_output_port_control(), plant.GetInputPort("control"))
    Ts = model.time_step
    loggers = {
        "state": LogVectorOutput(plant.GetOutputPort("state"), builder, Ts),
        "governor_diagnostics": LogVectorOutput(
            controller.GetOutputPort("governor_diagnostics"), builder, Ts
        ),
    }
    return ClosedLoop(builder.Build(), plant, controller, loggers, Ts)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument(
        "--training-worker",
        choices=TRAINING_WORKERS,
        default="process",
        help="where the trainer's rounds run ('process': no round shares the "
        "interpreter's lock, so only the re-plan is measured)",
    )
    args = parser.parse_args()
    config = load_config()
    model = make_skid_steer(config.model)
    c = config.controller
    switch = CHANGE + 1 + c.governor.replan_delay
    print(
        f"| replan_worker | change..switch ({CHANGE}..{switch}) p50 / p99 / max "
        "[ms] | whole run p50 / p99 / max [ms] | worst window max / run p50 "
        "| re-plan [ms] |"
    )
    print("| --- | --- | --- | --- | --- |")
    states = []
    for worker in REPLAN_WORKERS:
        controller_config = replace(
            c,
            learning_authority=3.0,
            mpc=replace(c.mpc, solver="clarabel"),
            governor=replace(c.governor, replan_worker=worker),
            learning=replace(c.learning, training_worker=args.training_worker),
        )
        closed_loop = loop(model, controller_config)
        windows, wholes, ratios, replans = [], [], [], []
        for _ in range(args.runs):
            with warnings.catch_warnings():
                # A missed deadline, if any, is in the figures.
                warnings.simplefilter("ignore")
                log = simulate(closed_loop, SAMPLES, realtime=True)
            book = GovernorDiagnostics(log["governor_diagnostics"].T)
            steps = log.step_ms
            window = steps[CHANGE : switch + 1]
            windows.append(window)
            wholes.append(steps)
            ratios.append(window.max() / np.median(steps))
            replans.append(book.replan_ms_max[-1])
            states.append(log.states)
        window, whole = np.concatenate(windows), np.concatenate(wholes)
        print(
            f"| {worker} | {np.median(window):.1f} / "
            f"{np.percentile(window, 99):.1f} / {window.max():.1f} "
            f"| {np.median(whole):.1f} / {np.percentile(whole, 99):.1f} / "
            f"{whole.max():.1f} | {max(ratios):.1f}x "
            f"| {min(replans):.0f}–{max(replans):.0f} |"
        )
    same = all(np.array_equal(s, states[0]) for s in states)
    print(
        f"\n{args.runs} runs each, training in a {args.training_worker}; every "
        f"run's states the same to the bit: {same}."
    )


if __name__ == "__main__":
    main()
