"""``python benchmarks/replan.py``: what a target change costs the loop, with
the re-plan in a worker thread and in a worker process
(``governor.replan_worker``). A benchmark: it prints a Markdown table, it
asserts nothing.

Paced at the wall clock (``simulate(realtime=True)``), as on a robot, Deep
MPC runs until sample 130, where the target moves by ``--offset``; the
re-plan switches in at 130 + 1 + ``governor.replan_delay``. Each run's step
times (``SimulationLog.step_ms``) from the change to the switch, and of the
whole run; the worst window's ratio to its run's median, and the sample it
peaked at; the change's and the switch's own samples.

- ``--scenario paper.yaml`` (the default): the paper's skid-steer (u^a_max
  = 3, the MPC solved by Clarabel) at rest at x^s; the target moves 0.1 m
  across the lane, so the re-plan falls back to SNOPT (the SQP's first QP
  is infeasible at rest), ≈ 1.3 s.
- ``--scenario pendulum.yaml`` (or another Drake robot's YAML): its
  ``MultibodyPlantModel``, controller and continuous plant as packaged;
  the target moves by ``--offset`` (0.1 on the first coordinate by
  default: for the pendulum 0.1 rad on θ, an equilibrium held by u^s =
  m g l sin 0.1). Its model reaches the worker process as the URDF it was
  parsed from. The Acrobot's upright moved by 0.05 rad at the shoulder
  needs the elbow at −0.12504 rad (its centre of mass over the shoulder):
  ``--scenario acrobot.yaml --offset 0.05 -0.12503915676752558 0 0``.
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from drake_deepmpc.closed_loop import ClosedLoop, is_continuous, simulate
from drake_deepmpc.config import REPLAN_WORKERS, TRAINING_WORKERS, replace
from drake_deepmpc.controllers import build_deep_mpc_controller
from drake_deepmpc.experiments.config import load_config
from drake_deepmpc.experiments.robots import SkidSteerConfig
from drake_deepmpc.systems.reference_governor import GovernorDiagnostics
from drake_deepmpc.world.alternating_target import AlternatingTarget
from drake_deepmpc.world.plant import ControlAffinePlant

CHANGE, SAMPLES = 130, 200


def loop(model, controller_config, offset, plant=None):
    """The closed loop whose target moves by ``offset`` at sample
    ``CHANGE``, on ``plant`` (None: eq. 1 with the model's h)."""
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("plant", plant or ControlAffinePlant(model))
    controller = builder.AddSystem(
        build_deep_mpc_controller(
            model,
            controller_config,
            name="deep_mpc",
            continuous_plant=is_continuous(plant),
        )
    )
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


def _scenario(name, offset, training_worker):
    """(model, a function of the worker giving the controller config, the
    target's offset, a function making a fresh plant) of ``name``."""
    config = load_config(name)
    model = config.model.make_model()
    c = config.controller
    skid_steer = isinstance(config.model, SkidSteerConfig)
    move = np.zeros(model.num_states)
    move[1 if skid_steer else 0] = 0.1
    if offset:
        move = np.array(offset, dtype=float)
    if skid_steer:
        c = replace(
            c,
            learning_authority=3.0,
            mpc=replace(c.mpc, solver="clarabel"),
            learning=replace(c.learning, training_worker=training_worker),
        )

    def controller_config(worker):
        return replace(c, governor=replace(c.governor, replan_worker=worker))

    return model, controller_config, move, lambda: config.model.make_plant(model)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument(
        "--scenario",
        default="paper.yaml",
        help="a packaged YAML (paper.yaml: the skid-steer; pendulum.yaml, "
        "acrobot.yaml, …: a Drake model)",
    )
    parser.add_argument(
        "--offset",
        nargs="+",
        type=float,
        help="the target's move, one number per state coordinate (default: "
        "0.1 on y for the skid-steer, on the first coordinate otherwise)",
    )
    parser.add_argument(
        "--training-worker",
        choices=TRAINING_WORKERS,
        default="process",
        help="the skid-steer's trainer ('process': no round shares the "
        "interpreter's lock, so only the re-plan is measured); a Drake "
        "robot's is its YAML's",
    )
    args = parser.parse_args()
    model, controller_config, move, new_plant = _scenario(
        args.scenario, args.offset, args.training_worker
    )
    switch = CHANGE + 1 + controller_config("thread").governor.replan_delay
    print(f"{args.scenario}: the target moves by {move.tolist()} at sample {CHANGE}\n")
    print(
        f"| replan_worker | change..switch ({CHANGE}..{switch}) p50 / p99 / max "
        "[ms] | whole run p50 / p99 / max [ms] | worst window max / run p50 "
        "| its sample | change / switch sample, median [ms] | re-plan [ms] |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- |")
    states = []
    for worker in REPLAN_WORKERS:
        windows, wholes, ratios, replans, worst = [], [], [], [], []
        for _ in range(args.runs):
            closed_loop = loop(model, controller_config(worker), move, new_plant())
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
            worst.append(CHANGE + int(np.argmax(window)))
            replans.append(book.replan_ms_max[-1])
            states.append(log.states)
        window, whole = np.concatenate(windows), np.concatenate(wholes)
        print(
            f"| {worker} | {np.median(window):.1f} / "
            f"{np.percentile(window, 99):.1f} / {window.max():.1f} "
            f"| {np.median(whole):.1f} / {np.percentile(whole, 99):.1f} / "
            f"{whole.max():.1f} | {max(ratios):.1f}x "
            f"| {worst[int(np.argmax(ratios))]} "
            f"| {np.median([w[0] for w in windows]):.1f} / "
            f"{np.median([w[-1] for w in windows]):.1f} "
            f"| {min(replans):.0f}–{max(replans):.0f} |"
        )
    same = all(np.array_equal(s, states[0]) for s in states)
    print(f"\n{args.runs} runs each; every run's states the same to the bit: {same}.")


if __name__ == "__main__":
    main()
