"""``make bench``: controller step times, horizon scaling, accuracy, the whole
paper experiment, a CasADi + IPOPT peer, per-sample deadlines in the diagram,
user-model Jacobians, start-up, the governor, the sweep and the soak, measured
in one run.

Prints medians, p99 and maxima and writes the tables to
``docs/benchmarks.md`` (``--write``) and the step-time histograms to
``docs/images/step_times.png``. This is a benchmark: nothing here asserts a
time.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from drake_deepmpc.config import GOVERNOR_SOLVERS, replace
from drake_deepmpc.experiments.config import load_config
from drake_deepmpc.experiments.paper import run_experiment
from drake_deepmpc.experiments.plain_loop import run_plain_loop
from drake_deepmpc.experiments.soak import run_soak
from drake_deepmpc.learning.features import FeatureNetwork
from drake_deepmpc.learning.torch_feature_map import TorchFeatureMap
from drake_deepmpc.learning.training import TrainingSettings
from drake_deepmpc.models.skid_steer import SkidSteerRobot
from drake_deepmpc.optimization.backends import Qp, Snopt, Sqp
from drake_deepmpc.planning import (
    ReferencePlanner,
    reduced_input_bounds,
    reference_preview,
)

sys.path.insert(0, str(Path(__file__).parent))
from casadi_peer import CasadiTrackingMpc  # noqa: E402

#: (label, backend): the exact NLP modes (SNOPT, SQP on whole Clarabel QPs
#: iterated to convergence, the default exact-Hessian SQP on condensed DAQP
#: QPs) and the real-time modes (one QP, condensed or whole, or three).
MODES = [
    ("nlp-snopt", Snopt()),
    ("nlp-sqp-clarabel", Qp("clarabel", iterations=30, tolerance=1e-9)),
    ("nlp-exact-sqp", Sqp()),
    ("rt-daqp", Qp("daqp")),
    ("rt-clarabel", Qp("clarabel")),
    ("rt-osqp", Qp("osqp")),
    ("rt3-daqp", Qp("daqp", iterations=3)),
]


HISTOGRAMS = Path(__file__).resolve().parents[1] / "docs" / "images" / "step_times.png"
SOAK_SAMPLES = 20000


def _config(backend, horizon=10):
    config = load_config()
    mpc = replace(config.controller.mpc, solver=backend, horizon=horizon)
    return replace(config, controller=replace(config.controller, mpc=mpc))


#: Sections 1 and 5 run this many rounds, each of the CasADi peer and of
#: every mode, so that a slow spell of this (shared, virtual) machine falls on
#: the peer and on ours alike.
ROUNDS = 3


def _pooled(per_round):
    """(median of the rounds' medians, p99, max over every sample) in ms."""
    every = 1e3 * np.concatenate([np.asarray(r) for r in per_round])
    median = 1e3 * float(np.median([np.median(r) for r in per_round]))
    return median, float(np.percentile(every, 99)), float(np.max(every))


def _peer_run(model, config, plan, steps):
    """5: the tracking OCP on CasADi + IPOPT, tube MPC loop: (seconds per
    sample, failures, states)."""
    mpc = config.controller.mpc
    peer = CasadiTrackingMpc(
        model,
        mpc.horizon,
        np.diag(mpc.state_weights),
        np.diag(mpc.input_weights),
        np.diag(mpc.terminal_weights),
        reduced_input_bounds(model, config.controller.learning_authority),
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
    return seconds, failures, np.array(states)


def paired_rounds(steps, rounds=ROUNDS):
    """1, 3 and 5 in ``rounds`` rounds: in each, the CasADi peer's tube MPC
    loop, then every mode's Deep MPC loop (1, 3: step time and accuracy) and
    tube MPC loop (5: against the peer). Times are the medians of the rounds'
    medians (p99 and max over every round's samples); a ratio to the peer is
    taken within each round, then its median over the rounds.

    Returns:
        (rows of 1, the peer's (median, p99, max) and failures, {mode: (MPC
        (median, p99, max), states, ratio)} of 5, {mode: Deep MPC step over
        the peer's MPC step}).
    """
    config = _config(MODES[0][1])
    model = config.model.make_model()
    plan = ReferencePlanner(model, config.controller).plan(
        model.initial_state, model.state_setpoint
    )
    peer_seconds, deep, tube, peer_failures = [], {}, {}, 0
    for _ in range(rounds):
        seconds, failures, peer_states = _peer_run(model, config, plan, steps)
        peer_seconds.append(seconds)
        peer_failures += failures
        for label, backend in MODES:
            controller = _config(backend).controller
            deep.setdefault(label, []).append(run_plain_loop(model, controller, steps))
            tube.setdefault(label, []).append(
                run_plain_loop(model, controller, steps, learning=False)
            )
    peer_medians = np.array([np.median(r) for r in peer_seconds])

    def ratio(results, times):
        return float(
            np.median(np.array([np.median(times(r)) for r in results]) / peer_medians)
        )

    rows, reference = [], deep[MODES[0][0]][0].states
    for label, results in deep.items():
        result = results[0]  # the rounds differ only in their times
        error = result.states - result.reference_states
        rows.append(
            {
                "mode": label,
                "step": _pooled([r.controller_step_times() for r in results]),
                "mpc": _pooled([r.times["mpc"] for r in results]),
                "adaptation": _pooled([r.times["adaptation"] for r in results]),
                "buffer": _pooled([r.times["buffer"] for r in results]),
                "tracking_rms": float(np.sqrt(np.mean(np.sum(error**2, axis=1)))),
                "distance_to_nlp": float(
                    np.sqrt(np.mean(np.sum((result.states - reference) ** 2, axis=1)))
                ),
                "failures": result.mpc_failures,
            }
        )
    ours = {
        label: (
            _pooled([r.times["mpc"] for r in results]),
            results[0].states[:-1],
            ratio(results, lambda r: r.times["mpc"]),
        )
        for label, results in tube.items()
    }
    deep_ratios = {
        label: ratio(results, lambda r: r.controller_step_times())
        for label, results in deep.items()
    }
    return rows, (_pooled(peer_seconds), peer_failures, peer_states), ours, deep_ratios


def horizon_scaling(steps, horizons=(10, 20, 40, 80), rounds=ROUNDS):
    """2: the same controller step for N in ``horizons``, in ``rounds``
    rounds that each run every N (so that a slow spell of the machine falls
    on every N alike): the median of the rounds' medians."""
    runs = {}
    for _ in range(rounds):
        for label, backend in MODES:
            for N in horizons:
                config = _config(backend, horizon=N)
                model = config.model.make_model()
                result = run_plain_loop(model, config.controller, steps)
                runs.setdefault((label, N), []).append(result.controller_step_times())
    return {key: _pooled(per_round) for key, per_round in runs.items()}


def paper_experiment_wall_time():
    """4: both controllers, T = 100, imports excluded (median of 3)."""
    out = {}
    for label, backend in (m for m in MODES if m[0] in ("nlp-snopt", "rt-daqp")):
        config = _config(backend)
        walls = []
        for _ in range(3):
            start = time.perf_counter()
            run_experiment(config)
            walls.append(time.perf_counter() - start)
        out[label] = float(np.median(walls))
    return out


#: The modes section 6 also runs with training in a worker process.
PROCESS_TRAINING_MODES = ("nlp-exact-sqp", "rt-daqp")


def _training_in_a_process(config):
    learning = replace(config.controller.learning, training_worker="process")
    return replace(config, controller=replace(config.controller, learning=learning))


def diagram_deadlines(steps):
    """6: every sample of a Deep MPC run in the Drake diagram (the Simulator,
    training in its background thread, and for some modes in a worker
    process), per mode: p50/p99/max and misses of the Ts = 50 ms deadline;
    training rounds and the hand-over waits."""
    runs = [(label, _config(backend)) for label, backend in MODES]
    runs += [
        (f"{label}, training process", _training_in_a_process(_config(backend)))
        for label, backend in MODES
        if label in PROCESS_TRAINING_MODES
    ]
    rows, samples = {}, {}
    for label, config in runs:
        result = run_experiment(config, controllers=["deep"])["deep"]
        m = result.metrics
        rows[label] = {
            "p50": m["controller_step_ms_median"],
            "p99": m["controller_step_ms_p99"],
            "max": m["controller_step_ms_max"],
            "misses": m["deadline_misses"],
            "round_max": m["training_round_ms_max"],
            "overruns": m["training_overruns"],
            "wait_max": m["training_wait_ms_max"],
        }
        samples[label] = result.log.step_ms
    return rows, samples


def plot_histograms(samples, path, deadline_ms):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(samples), 1, figsize=(7, 1.5 * len(samples) + 0.8))
    every = np.concatenate(list(samples.values()))
    bins = np.geomspace(max(every.min(), 1e-2), every.max() * 1.05, 60)
    for ax, (label, ms) in zip(axes, samples.items()):
        ax.hist(ms, bins=bins, color="tab:blue")
        ax.axvline(deadline_ms, color="tab:red", ls="--", lw=1)
        ax.set_xscale("log")
        ax.set_ylabel(label, rotation=0, ha="right", fontsize=8)
        ax.tick_params(labelsize=8)
    axes[0].set_title("Deep MPC sample times in the diagram (the red line: Ts)")
    axes[-1].set_xlabel("wall time per sample [ms]")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


class UntracedSkidSteer(SkidSteerRobot):
    """The paper's robot as if its f did not trace symbolically (e.g. a
    Python ``if`` on the state): Drake autodiff, knot by knot."""

    def _trace_derivatives(self):
        return None


def user_model_ratios(steps, repeats=3):
    """7: the controller step of the skid-steer, whose derivatives are the
    compiled symbolic trace of its f and g (what any model that traces
    gets), against the same model under autodiff (one that does not), per
    mode (plain loop, Deep MPC). The two alternate, ``repeats`` runs each, so
    that a slow spell of the machine falls on both.

    Returns:
        {mode: (symbolic ms, autodiff ms)}, medians of the runs' medians.
    """
    models = (SkidSteerRobot(), UntracedSkidSteer())
    assert [m.derivatives for m in models] == ["symbolic", "autodiff"]
    out = {}
    for label, backend in MODES:
        controller = _config(backend).controller
        medians = np.array(
            [
                [
                    np.median(
                        run_plain_loop(m, controller, steps).controller_step_times()
                    )
                    for m in models
                ]
                for _ in range(repeats)
            ]
        )
        out[label] = tuple(1e3 * np.median(medians, axis=0))
    return out


def startup_wall_time(repeats=3):
    """8: ``python -m drake_deepmpc run --solver clarabel`` as a whole process:
    imports, both runs, metrics and figures (median of ``repeats``)."""
    walls = []
    with tempfile.TemporaryDirectory() as out:
        for _ in range(repeats):
            start = time.perf_counter()
            subprocess.run(
                [sys.executable, "-m", "drake_deepmpc", "run", "--solver", "clarabel",
                 "--quiet", "--out", out],
                check=True, capture_output=True, env={**os.environ, "MPLBACKEND": "Agg"},
            )  # fmt: skip
            walls.append(time.perf_counter() - start)
    return float(np.median(walls)), float(np.max(walls))


def governor_times(repeats=3):
    """9: one eq. (8) plan, N = 100, per governor solver (median; the
    program built once, as a Context's is)."""
    config = load_config()
    model = config.model.make_model()
    out = {}
    for solver in GOVERNOR_SOLVERS:
        controller = replace(
            config.controller,
            governor=replace(config.controller.governor, solver=solver),
        )
        planner = ReferencePlanner(model, controller)
        program, walls = planner.make_program(), []
        for _ in range(repeats):
            start = time.perf_counter()
            plan = planner.plan(model.initial_state, model.state_setpoint, program)
            walls.append(time.perf_counter() - start)
        out[solver] = (1e3 * float(np.median(walls)), plan.cost, plan.solver)
    return out


def sweep_rate():
    """9: runs per second of the u^a_max sweep (real-time mode, 2 workers)."""
    from drake_deepmpc.experiments.sweep import default_executor, sweep

    config = _config(Qp("daqp"))
    with default_executor(2) as executor:
        result = sweep(config, (0.6, 3.0), (0, 1), executor=executor, progress=False)
    return len(result.rows) / result.wall_time, result.wall_time


def soak(samples):
    """10: the soak run (``make soak`` alone runs it too)."""
    config = _config(Qp("daqp"))
    # Re-plans in a worker process: in a thread their SNOPT solves slow the
    # samples beside them (``make soak``'s note).
    governor = replace(config.controller.governor, replan_worker="process")
    controller = replace(config.controller, learning_authority=3.0, governor=governor)
    return run_soak(config.model.make_model(), controller, samples)


def feature_map_costs(steps, rounds=ROUNDS, training_rounds=20):
    """11: the built-in MLP against its torch twin of the same size and
    weights (a TorchFeatureMap): u^a's per-sample cost (the adaptive layer's
    step in the plain loop, real-time mode), a training round (the paper's
    200 SGD steps of 16 on a full buffer of 40), alternated; and how far
    the two loops' u_t lie apart."""
    config = _config(Qp("daqp"))
    controller = config.controller
    model = config.model.make_model()
    learning = controller.learning
    builtin = FeatureNetwork(model.num_states, learning.hidden_sizes)
    params = builtin.initial_parameters(learning.seed)
    maps = {
        "built-in MLP (numpy)": builtin,
        "torch MLP (TorchFeatureMap)": TorchFeatureMap(
            builtin.torch_module(params), model.num_states
        ),
    }
    rng = np.random.default_rng(0)
    lower, upper = np.asarray(model.state_lower), np.asarray(model.state_upper)
    states = rng.uniform(lower, upper, size=(learning.buffer_capacity, lower.size))
    labels = rng.normal(size=(learning.buffer_capacity, model.num_inputs))
    K = rng.normal(scale=0.2, size=(builtin.num_features, model.num_inputs))
    samples = {label: [] for label in maps}
    round_times = {label: [] for label in maps}
    controls = {}
    for k in range(max(rounds, training_rounds)):
        for label, network in maps.items():
            if k < rounds:
                result = run_plain_loop(model, controller, steps, network=network)
                samples[label].append(result.times["adaptation"])
                controls[label] = result.controls
            if k < training_rounds:
                settings = TrainingSettings(
                    learning.sgd_iterations,
                    learning.batch_size,
                    learning.sgd_learning_rate,
                    (learning.seed, k),
                )
                start = time.perf_counter()
                network.train(params, K, states, labels, settings)
                round_times[label].append(time.perf_counter() - start)
    first, second = controls.values()
    return (
        {
            label: (_pooled(samples[label]), _pooled([round_times[label]]))
            for label in maps
        },
        float(np.max(np.abs(first - second))),
        1e3 * learning.transfer_delay * model.time_step,
    )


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


def report(steps, scaling_steps, soak_samples):
    lines = [f"Machine: {machine()}", ""]
    rows, peer, ours, deep_ratios = paired_rounds(steps)
    (peer_median, peer_p99, peer_max), peer_failures, peer_states = peer
    lines += [
        f"## 1, 3. Deep MPC controller step, N = 10, {steps} samples (u^a_max = 0.6), {ROUNDS} rounds",
        "",
        "Plain-loop computation (adaptation + buffer + MPC; training is off the loop). "
        f"Medians are the medians of {ROUNDS} rounds' medians, p99 and max over all "
        "their samples; each round also ran the CasADi peer of section 5, and the last "
        "column is the step's median over the peer's in the same round (median over "
        "the rounds).",
        "",
        "| mode | step median [ms] | p99 | max | MPC median | adaptation median |"
        " buffer median | step / CasADi | tracking_rms | RMS distance to NLP | MPC failures |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        lines.append(
            f"| {r['mode']} | {r['step'][0]:.3f} | {r['step'][1]:.3f} | {r['step'][2]:.3f} | {r['mpc'][0]:.3f} "
            f"| {r['adaptation'][0]:.3f} | {r['buffer'][0]:.3f} | {deep_ratios[r['mode']]:.3f} "
            f"| {r['tracking_rms']:.6f} | {r['distance_to_nlp']:.2e} | {r['failures']} |"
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
        f"## 2. Controller step median [ms] against the horizon N ({scaling_steps} samples, "
        f"the median of {ROUNDS} rounds that each run every N)",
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

    lines += [
        f"## 5. Peer: the same tracking OCP on CasADi + IPOPT (exact Hessian), tube MPC, {steps} samples, {ROUNDS} rounds",
        "",
        f"In the rounds of section 1; the ratio is taken within each round (median over the {ROUNDS}).",
        "",
        "| solver | MPC step median [ms] | p99 [ms] | max [ms] | ratio to CasADi/IPOPT | RMS distance to CasADi trajectory |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
        f"| CasADi + IPOPT | {peer_median:.3f} | {peer_p99:.3f} | {peer_max:.3f} | 1.00 | 0 |",
    ]
    for label, ((median, p99, worst), states, ratio) in ours.items():
        distance = np.sqrt(np.mean(np.sum((states - peer_states) ** 2, axis=1)))
        lines.append(
            f"| {label} | {median:.3f} | {p99:.3f} | {worst:.3f} | {ratio:.3f} | {distance:.2e} |"
        )
    lines.append(f"\nCasADi/IPOPT failures (all rounds): {peer_failures}")
    lines.append("")

    deadlines, samples = diagram_deadlines(steps)
    plot_histograms(samples, HISTOGRAMS, 50.0)
    lines += [
        f"## 6. Deep MPC in the Drake diagram: every sample against Ts = 50 ms, {steps} samples",
        "",
        "Each sample's wall time in the Simulator (u_t, the bookkeeping, the simulated "
        "plant and logging; a wait for the training thread's hand-over is listed apart). "
        'Training runs in the controller\'s thread, or ("training process", '
        "`learning.training_worker: process`) in a worker process: the same results. "
        f"Histograms: `{HISTOGRAMS.relative_to(HISTOGRAMS.parents[2])}`.",
        "",
        "| mode | p50 [ms] | p99 [ms] | max [ms] | deadline misses | training round max [ms] | training overruns | hand-over wait max [ms] |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for label, r in deadlines.items():
        lines.append(
            f"| {label} | {r['p50']:.3f} | {r['p99']:.3f} | {r['max']:.3f} | {r['misses']} "
            f"| {r['round_max']:.1f} | {r['overruns']} | {r['wait_max']:.1f} |"
        )
    lines.append("")

    ratios = user_model_ratios(30)
    lines += [
        "## 7. Compiled symbolic derivatives against autodiff, the skid-steer, Deep MPC plain loop, 30 samples, median of 3 alternating runs",
        "",
        "Symbolic: the base class's derivatives, compiled from a trace of f and g: the skid-steer's own, and any user model's that traces. Autodiff: the same model when it does not trace (Drake autodiff, knot by knot).",
        "",
        "| mode | symbolic median [ms] | autodiff median [ms] | ratio |",
        "| --- | ---: | ---: | ---: |",
    ]
    lines += [
        f"| {label} | {a:.3f} | {b:.3f} | {b / a:.2f} |"
        for label, (a, b) in ratios.items()
    ]
    lines.append("")

    startup = startup_wall_time()
    governor = governor_times()
    rate, sweep_wall = sweep_rate()
    lines += [
        "## 8, 9. Start-up, the governor, the sweep",
        "",
        f"- `python -m drake_deepmpc run --solver clarabel` (a whole process: imports, "
        f"every controller's 100-sample run, metrics, figures): median {startup[0]:.2f} s, max "
        f"{startup[1]:.2f} s (3 runs).",
    ]
    lines += [
        f"- Reference governor, eq. (8), N = 100, {solver}"
        f"{' (the default)' if solver == 'sqp' else ''}: "
        f"{ms:.0f} ms (cost {cost:.9f}, solved by {used})."
        for solver, (ms, cost, used) in governor.items()
    ]
    lines += [
        f"- Sweep, real-time mode, 2 workers, 4 runs of 100 samples: {rate:.2f} runs/s "
        f"({sweep_wall:.1f} s with Algorithm 1's data runs).",
        "",
    ]

    soaked = soak(soak_samples)
    first_mb, last_mb = soaked.memory_mb[0][1], soaked.memory_mb[-1][1]
    p99_first = soaked.window_p99(0, 1000)
    p99_last = soaked.window_p99(soak_samples - 1000, soak_samples)
    soak_figures = {
        "growth": 100 * (last_mb / first_mb - 1),
        "drift": 100 * (p99_last / p99_first - 1),
    }
    lines += [
        f"## 10. Soak: {soak_samples} samples, real-time mode, u^a_max = 3, set-point change every 1,000 (re-planned in a worker process), NaN state every 997",
        "",
        f"- Resident memory (with the worker processes') after 1,000 samples {first_mb:.1f} MB, at the end {last_mb:.1f} MB "
        f"({soak_figures['growth']:+.1f} %).",
        f"- p99 sample time (less the hand-over waits), first 1,000: {p99_first:.3f} ms, "
        f"last 1,000: {p99_last:.3f} ms ({soak_figures['drift']:+.1f} %); median "
        f"{np.median(soaked.step_ms):.3f} ms, max {soaked.step_ms.max():.1f} ms; "
        f"hand-over waits max {soaked.wait_ms.max():.1f} ms.",
        f"- Re-plans {soaked.counts['replans']} (refused targets "
        f"{soaked.counts['refused_targets']}, overruns {soaked.counts['replan_overruns']}), "
        f"MPC fallbacks {soaked.counts['mpc_failures']}, state faults "
        f"{soaked.counts['state_faults']}, max |u| {soaked.max_abs_u:.3f}, crashes 0, wall "
        f"{soaked.wall_time:.0f} s. Logs are streamed (cleared every 1,000 samples).",
        "",
    ]
    lines += feature_map_section(steps)
    lines += targets(
        rows, table, horizons, walls, ours, deep_ratios, deadlines, ratios, startup,
        soak_figures,
    )  # fmt: skip
    return "\n".join(lines)


def feature_map_section(steps):
    costs, distance, window = feature_map_costs(steps)
    lines = [
        f"## 11. Feature maps: the built-in MLP against a torch MLP of the same size and weights (5-8-12-4), {steps} samples, {ROUNDS} rounds",
        "",
        "u^a per sample: the adaptive layer's step (φ, eq. 14, the projection) in the "
        "plain loop, real-time mode. Training round: 200 SGD steps of 16 on a full "
        f"buffer of 40 (the default p̄; the paper gives no size), 20 rounds; its window is transfer_delay·Ts = {window:.0f} ms.",
        "",
        "| feature map | u^a p50 [ms] | p99 | max | round p50 [ms] | p99 | max | rounds inside the window |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |",
    ]
    for label, ((a50, a99, amax), (r50, r99, rmax)) in costs.items():
        lines.append(
            f"| {label} | {a50:.3f} | {a99:.3f} | {amax:.3f} | {r50:.1f} | {r99:.1f} "
            f"| {rmax:.1f} | {'all' if rmax <= window else 'not all'} |"
        )
    builtin, torchs = costs.values()
    lines += [
        "",
        f"- Ratios torch / built-in: u^a p50 {torchs[0][0] / builtin[0][0]:.1f}x, "
        f"round p50 {torchs[1][0] / builtin[1][0]:.1f}x.",
        f"- The two loops' u_t (training handed over every 20 samples): max |Δu| {distance:.1e}.",
        "",
    ]
    return lines


def targets(
    rows, table, horizons, walls, ours, deep_ratios, deadlines, ratios, startup, soaked
):
    """The real-time issue's targets, each judged on this run's numbers."""
    by_mode = {r["mode"]: r for r in rows}
    rt, nlp = by_mode["rt-daqp"], by_mode["nlp-snopt"]
    rms_change = 100 * (rt["tracking_rms"] - nlp["tracking_rms"]) / nlp["tracking_rms"]
    ratio = {label: r for label, (_, _, r) in ours.items()}
    exact = {label: r for label, r in ratio.items() if label.startswith("nlp")}
    growth = {
        label: table[(label, horizons[-1])][0] / table[(label, horizons[0])][0]
        for label, *_ in MODES
    }
    n_ratio = horizons[-1] / horizons[0]

    def verdict(ok):
        return "met" if ok else "missed"

    linear = [m for m, g in growth.items() if g <= n_ratio]
    real_time_misses = deadlines["rt-daqp"]["misses"]
    worst_autodiff = max(b / a for a, b in ratios.values())
    return [
        "## Targets, judged on this run",
        "",
        f"- Real-time mode, zero deadline misses in the diagram: rt-daqp "
        f"{real_time_misses} misses, p99 {deadlines['rt-daqp']['p99']:.3f} ms, max "
        f"{deadlines['rt-daqp']['max']:.3f} ms, training overruns "
        f"{deadlines['rt-daqp']['overruns']}: {verdict(real_time_misses == 0)}; "
        f"with training in a worker process p99 "
        f"{deadlines['rt-daqp, training process']['p99']:.3f} ms, max "
        f"{deadlines['rt-daqp, training process']['max']:.3f} ms, "
        f"{deadlines['rt-daqp, training process']['misses']} misses.",
        f"- Real-time Deep MPC step median <= 0.25 ms at N = 10: {rt['step'][0]:.3f} ms, "
        f"{verdict(rt['step'][0] <= 0.25)}; as a ratio to the CasADi peer in the same "
        f"rounds (the issue's <= 0.1x): {deep_ratios['rt-daqp']:.3f}, "
        f"{verdict(deep_ratios['rt-daqp'] <= 0.1)}.",
        f"- Real-time MPC <= 0.1x CasADi/IPOPT: ratio {ratio['rt-daqp']:.3f}, "
        f"{verdict(ratio['rt-daqp'] <= 0.1)}.",
        f"- Real-time tracking_rms within 1 % of the exact NLP: {rms_change:+.3f} %, "
        f"{verdict(abs(rms_change) <= 1.0)}.",
        "- Exact mode no slower than CasADi/IPOPT: "
        + ", ".join(f"{label} {r:.2f}x" for label, r in exact.items())
        + f", {verdict(min(exact.values()) <= 1.0)}.",
        f"- Step time growing at most linearly in N (x{n_ratio:g} from N = "
        f"{horizons[0]} to {horizons[-1]}): "
        + ", ".join(f"{m} x{g:.2f}" for m, g in growth.items())
        + f"; at most linear: {', '.join(linear) or 'none'}.",
        "- User models within 2x of the package's own derivatives: met by "
        "construction (the skid-steer's are the compiled trace of its f and g, "
        f"as any traceable model's); a model that does not trace (autodiff): "
        f"worst ratio {worst_autodiff:.2f}.",
        f"- `run --solver clarabel` under 4 s wall: median {startup[0]:.2f} s, "
        f"{verdict(startup[0] < 4.0)}.",
        f"- Paper experiment (imports excluded) under 3 s: real-time "
        f"{walls['rt-daqp']:.2f} s ({verdict(walls['rt-daqp'] < 3)}), SNOPT "
        f"{walls['nlp-snopt']:.2f} s.",
        f"- Soak: memory growth <= 10 % after the first 1,000 samples: "
        f"{soaked['growth']:+.1f} % ({verdict(soaked['growth'] <= 10)}); p99 of the last "
        f"1,000 within 20 % of the first 1,000: {soaked['drift']:+.1f} % "
        f"({verdict(abs(soaked['drift']) <= 20)}); zero crashes: met.",
    ]


#: Where the hand-copied sections of docs/benchmarks.md begin.
HAND_COPIED = "<!-- hand-copied below this line; make bench keeps it -->"


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--scaling-steps", type=int, default=30)
    parser.add_argument("--soak-samples", type=int, default=SOAK_SAMPLES)
    parser.add_argument("--write", help="also write the report to this Markdown file")
    args = parser.parse_args()
    text = report(args.steps, args.scaling_steps, args.soak_samples)
    print(text)
    if args.write:
        header = (
            "# Benchmarks\n\nWritten by `make bench` (`benchmarks/bench.py`); medians, "
            "99th percentiles and maxima of wall time per sample, measured in one run "
            "on this machine.\n\n"
        )
        path = Path(args.write)
        # A study too slow for make bench is copied in by hand below the
        # marker, with the command that printed it; keep it across runs.
        old = path.read_text() if path.is_file() else ""
        kept = old[old.index(HAND_COPIED) :] if HAND_COPIED in old else ""
        path.write_text(header + text + "\n" + ("\n" + kept if kept else ""))


if __name__ == "__main__":
    main()
