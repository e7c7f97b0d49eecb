"""Deep MPC step times of the real-time mode against N, and its tracking
against the exact mode (SNOPT), on the paper config.

Usage: ``python benchmarks/realtime_step.py [--steps 100] [--exact]``.
A benchmark: nothing here asserts a time.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from drake_deepmpc.config import replace
from drake_deepmpc.experiments.config import load_config, make_skid_steer
from drake_deepmpc.experiments.plain_loop import run_plain_loop


def _config(solver, horizon):
    config = load_config()
    mpc = replace(config.controller.mpc, solver=solver, horizon=horizon)
    return replace(config, controller=replace(config.controller, mpc=mpc))


def _run(solver, horizon, steps):
    config = _config(solver, horizon)
    model = make_skid_steer(config.model)
    result = run_plain_loop(model, config.controller, steps)
    ms = 1e3 * result.controller_step_times()
    mpc = 1e3 * np.asarray(result.times["mpc"])
    error = result.states - result.reference_states
    return {
        "step_median": float(np.median(ms)),
        "step_p99": float(np.percentile(ms, 99)),
        "step_max": float(np.max(ms)),
        "mpc_median": float(np.median(mpc)),
        "tracking_rms": float(np.sqrt(np.mean(np.sum(error**2, axis=1)))),
        "failures": result.mpc_failures,
    }


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--horizons", type=int, nargs="+", default=[10, 20, 40, 80])
    parser.add_argument("--solvers", nargs="+", default=["clarabel", "osqp"])
    parser.add_argument("--exact", action="store_true", help="also SNOPT at N=10")
    args = parser.parse_args()
    rows = {}
    if args.exact:
        rows["snopt", 10] = _run("snopt", 10, args.steps)
    for solver in args.solvers:
        for N in args.horizons:
            rows[solver, N] = _run(solver, N, args.steps)
    exact = rows.get(("snopt", 10))
    print("| solver | N | step median | p99 | max | MPC median | tracking_rms |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for (solver, N), r in rows.items():
        rel = ""
        if exact and N == 10 and solver != "snopt":
            rel = f" ({100 * (r['tracking_rms'] / exact['tracking_rms'] - 1):+.3f} %)"
        print(
            f"| {solver} | {N} | {r['step_median']:.3f} | {r['step_p99']:.3f} "
            f"| {r['step_max']:.3f} | {r['mpc_median']:.3f} "
            f"| {r['tracking_rms']:.6f}{rel} |"
        )
    print(json.dumps({f"{s}-{N}": r for (s, N), r in rows.items()}))


if __name__ == "__main__":
    main()
