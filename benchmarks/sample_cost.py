"""The cost of a closed-loop sample against the CasADi peer's MPC step, in
paired rounds: each round runs the peer's tube MPC loop
(:mod:`casadi_peer`), the plain loop of Deep MPC (the algorithm alone:
adaptation + buffer + MPC), the paper's Deep MPC run in the Drake diagram
(``run --solver daqp``'s ``controller_step_ms_median``) and the same
diagram logging x, u and h alone (``build_closed_loop(...,
logged_outputs=())``: no diagnostic computed for a logger), so that a slow
spell of a shared machine falls on all four alike. Prints each round's
medians and ratios, then the medians over the rounds. ``--outputs`` instead
prints what logging each controller output adds to the median sample of the
diagram that logs x, u and h. A benchmark: nothing here asserts a time.

    python benchmarks/sample_cost.py --rounds 5 [--outputs]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from drake_deepmpc.closed_loop import build_closed_loop, set_initial_state, simulate
from drake_deepmpc.config import replace
from drake_deepmpc.controllers import build_deep_mpc_controller
from drake_deepmpc.experiments.config import load_config
from drake_deepmpc.experiments.paper import run_experiment
from drake_deepmpc.experiments.plain_loop import run_plain_loop
from drake_deepmpc.planning.reference_planner import ReferencePlanner

sys.path.insert(0, str(Path(__file__).parent))
from bench import _peer_run  # noqa: E402


def _daqp(config):
    controller = config.controller
    mpc = replace(controller.mpc, solver="daqp")
    return replace(config, controller=replace(controller, mpc=mpc))


def _diagram(config, model, steps, logged=()):
    """Per-sample times [ms] of the paper's Deep MPC diagram logging x, u, h
    and the controller outputs ``logged``."""
    controller = build_deep_mpc_controller(model, config.controller.resolved(model))
    loop = build_closed_loop(model, controller, logged_outputs=logged)
    context = loop.diagram.CreateDefaultContext()
    set_initial_state(loop, context, model.initial_state)
    return simulate(loop, steps, context).step_ms


def output_costs(config, model, steps, rounds):
    """Prints, per logged controller output, the median sample's growth [µs]
    over the diagram that logs x, u and h (medians over ``rounds`` rounds,
    each running every variant)."""
    controller = build_deep_mpc_controller(model, config.controller.resolved(model))
    loop = build_closed_loop(model, controller)
    names = [n for n in loop.loggers if n not in ("state", "disturbance", "control")]
    medians = {name: [] for name in [None, *names]}
    for _ in range(rounds):
        for name in medians:
            logged = () if name is None else (name,)
            medians[name].append(np.median(_diagram(config, model, steps, logged)))
    base = np.median(medians[None])
    print(f"x, u, h logged: median sample {1e3 * base:.1f} µs; each output adds:")
    for name in names:
        print(f"  {name}: {1e3 * (np.median(medians[name]) - base):+.1f} µs")


def paired_round(config, model, plan, steps):
    """One round: {name: per-sample times [ms]} of the peer's MPC step, the
    plain loop's Deep MPC step and the diagram's Deep MPC sample, with every
    output logged and with x, u and h alone."""
    peer, _, _ = _peer_run(model, config, plan, steps)
    plain = run_plain_loop(model, config.controller, steps).controller_step_times()
    diagram = run_experiment(config, controllers=["deep"])["deep"].log.step_ms
    return {
        "peer": 1e3 * np.asarray(peer),
        "plain": 1e3 * np.asarray(plain),
        "diagram": np.asarray(diagram),
        "unlogged": np.asarray(_diagram(config, model, steps)),
    }


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--outputs", action="store_true")
    args = parser.parse_args()
    config = _daqp(load_config())
    steps = config.steps
    model = config.model.make_model()
    if args.outputs:
        output_costs(config, model, steps, args.rounds)
        return
    plan = ReferencePlanner(model, config.controller).plan(
        model.initial_state, model.state_setpoint
    )
    names = ("peer", "plain", "diagram", "unlogged")
    ratios = {name: [] for name in names[1:]}
    medians = {name: [] for name in names}
    p99 = {name: [] for name in names}
    for k in range(args.rounds):
        times = paired_round(config, model, plan, steps)
        for name, t in times.items():
            medians[name].append(np.median(t))
            p99[name].append(np.percentile(t, 99))
        for name in ratios:
            ratios[name].append(medians[name][-1] / medians["peer"][-1])
        print(
            f"round {k}: peer {medians['peer'][-1]:.3f} ms, plain loop "
            f"{medians['plain'][-1]:.3f} ms ({ratios['plain'][-1]:.3f}x), diagram "
            f"{medians['diagram'][-1]:.3f} ms ({ratios['diagram'][-1]:.3f}x), "
            f"x, u, h logged {medians['unlogged'][-1]:.3f} ms "
            f"({ratios['unlogged'][-1]:.3f}x)",
            flush=True,
        )
    print(f"medians over {args.rounds} rounds (ms; p99 the rounds' median p99):")
    for name in medians:
        ratio = "" if name == "peer" else f", {np.median(ratios[name]):.3f}x the peer"
        print(
            f"  {name}: median {np.median(medians[name]):.3f}, "
            f"p99 {np.median(p99[name]):.3f}{ratio}"
        )


if __name__ == "__main__":
    main()
