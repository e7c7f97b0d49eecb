"""``make bench``: controller step times, horizon scaling, accuracy, the whole
paper experiment, and a CasADi + IPOPT peer, measured in one run.

Prints medians and p95 and writes the tables to ``docs/benchmarks.md``
(``--write``). This is a benchmark: nothing here asserts a time.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from drake_deepmpc.config import load_config, make_skid_steer, replace
from drake_deepmpc.experiments.paper import run_experiment
from drake_deepmpc.experiments.plain_loop import run_plain_loop
from drake_deepmpc.systems.reference_governor import (
    ReferenceGovernor,
    reference_preview,
)

sys.path.insert(0, str(Path(__file__).parent))
from casadi_peer import CasadiTrackingMpc  # noqa: E402

#: (label, solver, SQP iterations, SQP tolerance): the exact NLP modes
#: (SNOPT, and SQP on Clarabel iterated to convergence) and the real-time
#: modes (one QP, or three).
MODES = [
    ("nlp-snopt", "snopt", 1, 0.0),
    ("nlp-sqp-clarabel", "clarabel", 30, 1e-9),
    # The exact-Hessian SQP (its own mpc.exact_sqp_* limits apply).
    ("nlp-exact-sqp", "sqp", 1, 0.0),
    ("rt-clarabel", "clarabel", 1, 0.0),
    ("rt-osqp", "osqp", 1, 0.0),
    ("rt3-clarabel", "clarabel", 3, 0.0),
]


def _config(solver, iterations, tolerance=0.0, horizon=10):
    config = load_config()
    mpc = replace(
        config.controller.mpc,
        solver=solver,
        sqp_iterations=iterations,
        sqp_tolerance=tolerance,
        horizon=horizon,
    )
    return replace(config, controller=replace(config.controller, mpc=mpc))


def _stats(seconds):
    ms = 1e3 * np.asarray(seconds)
    return float(np.median(ms)), float(np.percentile(ms, 95))


def controller_steps(steps):
    """1 and 3: per-step time and accuracy of each mode, Deep MPC, N = 10."""
    rows, reference = [], None
    for label, *mode in MODES:
        config = _config(*mode)
        model = make_skid_steer(config.model)
        result = run_plain_loop(model, config.controller, steps)
        if reference is None:
            reference = result.states
        error = result.states - result.reference_states
        rows.append(
            {
                "mode": label,
                "step": _stats(result.controller_step_times()),
                "mpc": _stats(result.times["mpc"]),
                "adaptation": _stats(result.times["adaptation"]),
                "buffer": _stats(result.times["buffer"]),
                "tracking_rms": float(np.sqrt(np.mean(np.sum(error**2, axis=1)))),
                "distance_to_nlp": float(
                    np.sqrt(np.mean(np.sum((result.states - reference) ** 2, axis=1)))
                ),
                "failures": result.mpc_failures,
            }
        )
    return rows


def horizon_scaling(steps, horizons=(10, 20, 40, 80)):
    """2: the same controller step for N in ``horizons``."""
    table = {}
    for label, *mode in MODES:
        for N in horizons:
            config = _config(*mode, horizon=N)
            model = make_skid_steer(config.model)
            result = run_plain_loop(model, config.controller, steps)
            table[(label, N)] = _stats(result.controller_step_times())
    return table


def paper_experiment_wall_time():
    """4: both controllers, T = 100, imports excluded (median of 3)."""
    out = {}
    for label, *mode in (m for m in MODES if m[0] in ("nlp-snopt", "rt-clarabel")):
        config = _config(*mode)
        walls = []
        for _ in range(3):
            start = time.perf_counter()
            run_experiment(config)
            walls.append(time.perf_counter() - start)
        out[label] = float(np.median(walls))
    return out


def casadi_peer(steps):
    """5: the tracking OCP on CasADi + IPOPT against ours, tube MPC loop."""
    config = _config(*MODES[0][1:])
    model = make_skid_steer(config.model)
    mpc = config.controller.mpc
    u_bar = model.u_max - config.controller.learning_authority
    peer = CasadiTrackingMpc(
        model,
        mpc.horizon,
        np.diag(mpc.state_weights),
        np.diag(mpc.input_weights),
        np.diag(mpc.terminal_weights),
        u_bar,
    )
    plan = ReferenceGovernor(model, config.controller).plan(
        model.initial_state, model.state_setpoint
    )
    x, previous, seconds, states, failures = model.initial_state.copy(), None, [], [], 0
    ua = np.zeros(model.num_inputs)
    for t in range(steps):
        xr, ur = reference_preview(plan, t, mpc.horizon)
        start = time.perf_counter()
        u, previous, ok, _ = peer.solve(x, ua, xr, ur, previous)
        seconds.append(time.perf_counter() - start)
        failures += not ok
        states.append(x)
        x = model.true_dynamics(x, u)
    ours = {}
    for label, *mode in MODES:
        controller = _config(*mode).controller
        result = run_plain_loop(model, controller, steps, learning=False)
        ours[label] = (_stats(result.times["mpc"]), result.states[:-1])
    peer_states = np.array(states)
    return _stats(seconds), failures, ours, peer_states


def machine():
    cpu = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    from importlib.metadata import version

    import casadi
    import torch

    drake_version = version("drake")
    return (
        f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"Drake {drake_version}, torch {torch.__version__}, CasADi {casadi.__version__}"
    )


def report(steps, scaling_steps):
    lines = [f"Machine: {machine()}", ""]
    rows = controller_steps(steps)
    lines += [
        f"## 1, 3. Deep MPC controller step, N = 10, {steps} samples (u^a_max = 0.6)",
        "",
        "| mode | step median [ms] | step p95 [ms] | MPC median | adaptation median |"
        " buffer median | tracking_rms | RMS distance to NLP | MPC failures |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        lines.append(
            f"| {r['mode']} | {r['step'][0]:.3f} | {r['step'][1]:.3f} | {r['mpc'][0]:.3f} "
            f"| {r['adaptation'][0]:.3f} | {r['buffer'][0]:.3f} | {r['tracking_rms']:.6f} "
            f"| {r['distance_to_nlp']:.2e} | {r['failures']} |"
        )
    nlp_rms = rows[0]["tracking_rms"]
    lines.append("")
    for r in rows[1:]:
        change = 100 * (r["tracking_rms"] - nlp_rms) / nlp_rms
        lines.append(
            f"- {r['mode']}: tracking_rms {change:+.3f} % against the exact NLP"
        )
    lines.append("")

    table = horizon_scaling(scaling_steps)
    horizons = sorted({N for _, N in table})
    lines += [
        f"## 2. Controller step median [ms] against the horizon N ({scaling_steps} samples)",
        "",
        "| mode | " + " | ".join(f"N={N}" for N in horizons) + " | ratio N=80/N=10 |",
        "| --- | " + " | ".join("---:" for _ in horizons) + " | ---: |",
    ]
    for label, *_ in MODES:
        medians = [table[(label, N)][0] for N in horizons]
        lines.append(
            f"| {label} | "
            + " | ".join(f"{v:.3f}" for v in medians)
            + f" | {medians[-1] / medians[0]:.2f} (N ratio {horizons[-1] // horizons[0]}) |"
        )
    lines.append("")

    walls = paper_experiment_wall_time()
    lines += [
        "## 4. The paper experiment, tube + Deep MPC, T = 100, imports excluded",
        "",
        "| mode | wall time [s] (median of 3) |",
        "| --- | ---: |",
    ]
    lines += [f"| {label} | {wall:.2f} |" for label, wall in walls.items()]
    lines.append("")

    (peer_median, peer_p95), peer_failures, ours, peer_states = casadi_peer(steps)
    lines += [
        f"## 5. Peer: the same tracking OCP on CasADi + IPOPT (exact Hessian), tube MPC, {steps} samples",
        "",
        "| solver | MPC step median [ms] | p95 [ms] | ratio to CasADi/IPOPT | RMS distance to CasADi trajectory |",
        "| --- | ---: | ---: | ---: | ---: |",
        f"| CasADi + IPOPT | {peer_median:.3f} | {peer_p95:.3f} | 1.00 | 0 |",
    ]
    for label, ((median, p95), states) in ours.items():
        distance = np.sqrt(np.mean(np.sum((states - peer_states) ** 2, axis=1)))
        lines.append(
            f"| {label} | {median:.3f} | {p95:.3f} | {median / peer_median:.3f} | {distance:.2e} |"
        )
    lines.append(f"\nCasADi/IPOPT failures: {peer_failures}")
    lines += ["", *targets(rows, table, horizons, walls, peer_median, ours)]
    return "\n".join(lines)


def targets(rows, table, horizons, walls, peer_median, ours):
    """The real-time issue's targets, each judged on this run's numbers."""
    by_mode = {r["mode"]: r for r in rows}
    rt, nlp = by_mode["rt-clarabel"], by_mode["nlp-snopt"]
    rms_change = 100 * (rt["tracking_rms"] - nlp["tracking_rms"]) / nlp["tracking_rms"]
    ratio = {label: median / peer_median for label, ((median, _), _) in ours.items()}
    growth = {
        label: table[(label, horizons[-1])][0] / table[(label, horizons[0])][0]
        for label, *_ in MODES
    }
    n_ratio = horizons[-1] / horizons[0]

    def verdict(ok):
        return "met" if ok else "missed"

    linear = [m for m, g in growth.items() if g <= n_ratio]
    return [
        "## Targets, judged on this run",
        "",
        f"- Real-time step median <= 1 ms at N = 10: {rt['step'][0]:.3f} ms, "
        f"{verdict(rt['step'][0] <= 1.0)}.",
        f"- Real-time MPC <= 1/3 of CasADi/IPOPT: ratio {ratio['rt-clarabel']:.3f}, "
        f"{verdict(ratio['rt-clarabel'] <= 1 / 3)}.",
        f"- Real-time tracking_rms within 1 % of the exact NLP: {rms_change:+.3f} %, "
        f"{verdict(abs(rms_change) <= 1.0)}.",
        f"- Exact NLP no slower than CasADi/IPOPT: SNOPT {ratio['nlp-snopt']:.2f}x, "
        f"SQP to convergence {ratio['nlp-sqp-clarabel']:.2f}x, "
        f"exact-Hessian SQP {ratio['nlp-exact-sqp']:.2f}x, "
        f"{verdict(min(ratio['nlp-snopt'], ratio['nlp-exact-sqp']) <= 1.0)}. "
        "SNOPT builds a dense quasi-Newton Hessian and calls the Python dynamics "
        "about 50 times per sample (Drake passes it no exact Hessian); the SQP's "
        "Hessian is the cost's alone, and with Q_f = 1e5 the large multipliers make "
        "it converge linearly (about a dozen QPs per sample); the exact-Hessian SQP "
        "takes 2-3.",
        f"- Step time no faster than linear in N (x{n_ratio:g} from N = "
        f"{horizons[0]} to {horizons[-1]}): "
        + ", ".join(f"{m} x{g:.2f}" for m, g in growth.items())
        + f"; linear or better: {', '.join(linear) or 'none'}.",
        f"- Paper experiment under 3 s: real-time {walls['rt-clarabel']:.2f} s "
        f"({verdict(walls['rt-clarabel'] < 3)}), SNOPT {walls['nlp-snopt']:.2f} s.",
    ]


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--scaling-steps", type=int, default=30)
    parser.add_argument("--write", help="also write the report to this Markdown file")
    args = parser.parse_args()
    text = report(args.steps, args.scaling_steps)
    print(text)
    if args.write:
        header = (
            "# Benchmarks\n\nWritten by `make bench` (`benchmarks/bench.py`); medians and "
            "95th percentiles of wall time per sample, measured in one run on this "
            "machine.\n\n"
        )
        Path(args.write).write_text(header + text + "\n")


if __name__ == "__main__":
    main()
