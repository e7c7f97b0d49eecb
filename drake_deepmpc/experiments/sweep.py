"""The learning-authority study: tube, Deep and observer MPC over a grid of u^a_max,
seeds (initial states), output-layer projections and disturbance scales, on
any `concurrent.futures.Executor`.

Each run is a pure function of (config, point): its initial state and every
random draw come from the seed, so results do not depend on where or in what
order the runs execute (a process pool, a Dask cluster, or in turn).
"""

from __future__ import annotations

import csv
import multiprocessing
import time
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from drake_deepmpc.config import replace
from drake_deepmpc.experiments.authority import (
    estimate_learning_authority,
    perturbed_initial_states,
)
from drake_deepmpc.experiments.authority_report import (
    AuthorityReport,
    authority_report,
    infeasible_report,
)
from drake_deepmpc.experiments.config import ExperimentConfig
from drake_deepmpc.planning.reference_planner import InfeasibleReferenceError

#: The metrics kept per controller in the sweep's table.
METRICS = ("tracking_rms", "final_error", "max_abs_u", "mpc_failures")
DEEP_METRICS = ("utilde_rms", "projection_active_fraction", "ua_peak_ratio")
#: The controllers each point runs.
SWEPT = ("tube", "deep", "observer")


@dataclass(frozen=True)
class SweepPoint:
    """One run of the grid."""

    ua_max: float
    seed: int
    projection: str = "paper"
    disturbance_scale: float = 1.0  # times the config's h


@dataclass
class SweepResult:
    """All runs, sorted by (projection, disturbance scale, u^a_max, seed),
    and Algorithm 1's value per disturbance scale."""

    rows: list
    algorithm1_ua_max: dict  # disturbance scale -> u^a_max
    wall_time: float = 0.0


def default_ua_grid(model, algorithm1_value, count=7):
    """0 to 0.9 of the largest admissible u^a_max (half the narrowest input
    range: u_max for the symmetric box), with the paper's 0.6 and the
    Algorithm 1 value, each kept only where admissible.

    Args:
        model: The controller's model.
        algorithm1_value: Algorithm 1's u^a_max.
        count: The number of evenly spaced values.
    """
    limit = model.input_half_width
    grid = set(np.round(np.linspace(0.0, 0.9 * limit, count), 6).tolist())
    grid |= {0.6, round(float(algorithm1_value), 6)}
    return sorted(v for v in grid if v < limit)


def seeded_start(config, controller, seed):
    """``config`` with ``controller`` and the x_0 of ``seed``: x_0 +
    U(−spread, spread) (the config's ``authority_estimation`` spread) drawn
    from ``seed`` and clipped into the X_r of ``controller``, where each seed
    of a study starts.

    Args:
        config: The :class:`~drake_deepmpc.experiments.config.ExperimentConfig`.
        controller: The controller config of the run.
        seed: Seeds x_0.
    """
    base = config.model.make_model()
    spread = config.authority_estimation.spread(base)
    rng = np.random.default_rng([seed, 7])
    x0 = perturbed_initial_states(base, controller, rng, spread, 1)[0]
    model = replace(config.model, initial_state=x0.tolist())
    return replace(config, model=model, controller=controller)


def _scaled(model_config, point):
    scale = model_config.disturbance_scale * point.disturbance_scale
    return replace(model_config, disturbance_scale=scale)


def run_point(config: ExperimentConfig, point: SweepPoint) -> dict:
    """Tube, Deep and observer MPC at ``point`` (with the config's
    measurement noise): a pure function of its arguments.

    Args:
        config: The :class:`~drake_deepmpc.experiments.config.ExperimentConfig`.
        point: The grid point: u^a_max, seed, projection and disturbance scale.
    """
    from drake_deepmpc.experiments.paper import run_controller

    controller = replace(
        config.controller,
        learning_authority=point.ua_max,
        learning=replace(
            config.controller.learning, seed=point.seed, projection=point.projection
        ),
    )
    seeded = seeded_start(config, controller, point.seed)
    x0 = np.asarray(seeded.model.initial_state)
    model = _scaled(seeded.model, point).make_model()
    row = {
        "projection": point.projection,
        "disturbance_scale": point.disturbance_scale,
        "ua_max": point.ua_max,
        "seed": point.seed,
    }
    row |= {f"x0_{i}": float(v) for i, v in enumerate(x0)}
    noise = {
        "measurement_noise": config.measurement_noise,
        "noise_seed": config.noise_seed,
    }
    try:
        tube = run_controller("tube", model, controller, config.steps, **noise)
        plan = {"reference_plan": tube.reference_plan, **noise}
        deep = run_controller("deep", model, controller, config.steps, **plan)
        observer = run_controller("observer", model, controller, config.steps, **plan)
    except Exception as error:
        # A run that fails, whatever the cause, is a row with its error: the
        # sweep goes on and its summary counts the point as not ok.
        if isinstance(error, InfeasibleReferenceError):
            report = infeasible_report(model, point.ua_max, error)
        else:
            report = AuthorityReport(point.ua_max, np.nan, np.nan, 0)
            report.warnings.append(f"the run raised {type(error).__name__}: {error}")
        row |= {f"{c}_{k}": np.nan for c in SWEPT for k in METRICS}
        row |= {f"deep_{k}": np.nan for k in DEEP_METRICS}
        row |= {"feasible": 0} | {f"{c}_mpc_failures": config.steps for c in SWEPT}
        row["error"] = f"{type(error).__name__}: {error}"
    else:
        report = authority_report(model, deep.log, point.ua_max, deep.projection)
        row["feasible"] = 1
        row["error"] = ""
        for name, result in (("tube", tube), ("deep", deep), ("observer", observer)):
            row |= {f"{name}_{k}": float(result.metrics[k]) for k in METRICS}
        row |= {f"deep_{k}": float(deep.metrics[k]) for k in DEEP_METRICS}
    row |= {
        "run_ua_max_estimate": report.estimated_ua_max,
        "learning_starved": int(report.starved),
        "mpc_short_of_authority": int(report.mpc_short_of_authority),
        "report": report.text(),
    }
    return row


def default_executor(jobs):
    """A process pool of ``jobs`` workers (spawned: torch and Drake do not
    survive a fork with their threads).

    Args:
        jobs: The number of worker processes.
    """
    return ProcessPoolExecutor(
        max_workers=jobs, mp_context=multiprocessing.get_context("spawn")
    )


def sweep(
    config: ExperimentConfig,
    ua_values=None,
    seeds=(0, 1, 2),
    executor: Executor | None = None,
    progress=True,
    projections=("paper",),
    disturbance_scales=(1.0,),
) -> SweepResult:
    """Runs the grid ``projections`` × ``disturbance_scales`` × ``ua_values``
    × ``seeds`` (default u^a_max grid: :func:`default_ua_grid` at scale 1)
    on ``executor`` (None: one run after another in this process).

    Args:
        config: The :class:`~drake_deepmpc.experiments.config.ExperimentConfig`.
        ua_values: The u^a_max values, or None for the default grid.
        seeds: The seeds of x_0 and the learning.
        executor: A ``concurrent.futures`` executor, or None.
        progress: Whether to show a progress bar of the runs on stderr.
        projections: The projections, of
            :data:`~drake_deepmpc.learning.adaptation.PROJECTIONS`.
        disturbance_scales: The factors on h's scale.

    Returns:
        A :class:`SweepResult`.
    """
    start = time.perf_counter()
    model = config.model.make_model()
    algorithm1 = {}
    for scale in disturbance_scales:
        scaled = _scaled(config.model, SweepPoint(0, 0, "paper", scale)).make_model()
        algorithm1[float(scale)] = estimate_learning_authority(
            scaled, config.controller, config.authority_estimation
        )[1]
    if ua_values is None:
        ua_values = default_ua_grid(model, algorithm1[float(disturbance_scales[0])])
    points = [
        SweepPoint(float(ua), int(seed), projection, float(scale))
        for projection in projections
        for scale in disturbance_scales
        for ua in ua_values
        for seed in seeds
    ]
    if executor is None:
        runs = (run_point(config, point) for point in points)
    else:
        futures = [executor.submit(run_point, config, point) for point in points]
        runs = (future.result() for future in as_completed(futures))
    bar = tqdm(
        runs,
        total=len(points),
        desc="sweep",
        unit="run",
        disable=None if progress else True,
    )
    rows = sorted(bar, key=_row_key)
    return SweepResult(rows, algorithm1, time.perf_counter() - start)


def _row_key(row):
    return (row["projection"], row["disturbance_scale"], row["ua_max"], row["seed"])


def write_csv(result: SweepResult, path):
    """One row per run (the per-run report text included).

    Args:
        result: The :class:`SweepResult`.
        path: The CSV file.

    Returns:
        The path.
    """
    path = Path(path)
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(result.rows[0]))
        writer.writeheader()
        writer.writerows(result.rows)
    return path


def summarize(result: SweepResult):
    """Per (projection, disturbance scale, u^a_max): mean and standard
    deviation over seeds, and rates.

    Args:
        result: The :class:`SweepResult`.
    """
    table = []
    groups = sorted({_row_key(r)[:3] for r in result.rows})
    for projection, scale, value in groups:
        rows = [r for r in result.rows if _row_key(r)[:3] == (projection, scale, value)]

        def stat(name, rows=rows):
            v = np.array([r[name] for r in rows], dtype=float)
            v = v[np.isfinite(v)]
            return (float(v.mean()), float(v.std())) if v.size else (np.nan, np.nan)

        table.append(
            {
                "projection": projection,
                "disturbance_scale": scale,
                "ua_max": float(value),
                "runs": len(rows),
                "feasible": int(sum(r["feasible"] for r in rows)),
                **{f"{c}_tracking_rms": stat(f"{c}_tracking_rms") for c in SWEPT},
                "deep_utilde_rms": stat("deep_utilde_rms"),
                "projection_active": stat("deep_projection_active_fraction"),
                "ua_peak_ratio": stat("deep_ua_peak_ratio"),
                "mpc_failures_per_run": float(
                    np.mean([r["deep_mpc_failures"] for r in rows])
                ),
                "starved": int(sum(r["learning_starved"] for r in rows)),
            }
        )
    return table


def format_summary(result: SweepResult, steps):
    """The summary table as plain text.

    Args:
        result: The :class:`SweepResult`.
        steps: The samples per run, for the failure rate's caption.
    """
    algorithm1 = ", ".join(
        f"{value:.4f} at scale {scale:g}"
        for scale, value in result.algorithm1_ua_max.items()
    )
    lines = [
        f"Algorithm 1: u^a_max = {algorithm1}",
        f"{'proj.':>6} {'scale':>5} {'u^a_max':>8} {'runs':>4} {'ok':>3} "
        f"{'tube rms':>17} {'deep rms':>17} {'observer rms':>17} "
        f"{'deep ũ rms':>17} {'proj. act.':>10} "
        f"{'peak/ua':>7} {'MPC fail/run':>12} {'starved':>7}",
    ]
    for s in summarize(result):

        def pm(pair):
            return f"{pair[0]:8.4f} ± {pair[1]:6.4f}"

        lines.append(
            f"{s['projection']:>6} {s['disturbance_scale']:5.2g} {s['ua_max']:8.3f} "
            f"{s['runs']:4d} {s['feasible']:3d} "
            f"{pm(s['tube_tracking_rms'])} {pm(s['deep_tracking_rms'])} "
            f"{pm(s['observer_tracking_rms'])} "
            f"{pm(s['deep_utilde_rms'])} {s['projection_active'][0]:10.2f} "
            f"{s['ua_peak_ratio'][0]:7.2f} {s['mpc_failures_per_run']:12.2f} "
            f"{s['starved']:7d}"
        )
    lines.append(
        f"(MPC fail/run: failed samples per run of {steps}; an infeasible "
        "reference counts all of them; peak/ua: max |u^a| / u^a_max)"
    )
    return "\n".join(lines)


def plot_sweep(result: SweepResult, steps):
    """Per disturbance scale: tracking_rms against u^a_max (mean ± std over
    seeds) of tube and observer MPC and of Deep MPC for each projection,
    Algorithm 1's value, and Deep MPC's failure rate on a second axis; one
    legend, right of the axes.

    Args:
        result: The :class:`SweepResult`.
        steps: The samples per run, the failure rate's denominator.
    """
    import matplotlib.pyplot as plt

    from drake_deepmpc.plotting import COLORS, LABELS, LEGEND_WIDTH

    table = summarize(result)
    scales = sorted({s["disturbance_scale"] for s in table})
    projections = sorted({s["projection"] for s in table})
    width = 5.2 * len(scales) + LEGEND_WIDTH + 0.6
    fig, axes = plt.subplots(1, len(scales), figsize=(width, 4), squeeze=False)
    deep = {"paper": "deep", "l1": "deep_l1"}
    for ax, scale in zip(axes[0], scales):
        rate = ax.twinx()
        for projection in projections:
            rows = [
                s
                for s in table
                if s["disturbance_scale"] == scale and s["projection"] == projection
            ]
            ua = np.array([s["ua_max"] for s in rows])
            name = deep.get(projection, "deep")
            series = [("deep_tracking_rms", "-", name, f"Deep MPC ({projection})")]
            if projection == projections[0]:
                for other in ("tube", "observer"):
                    series.append((f"{other}_tracking_rms", "--", other, LABELS[other]))
            for key, style, color_of, label in series:
                color = COLORS[color_of]
                mean = np.array([s[key][0] for s in rows])
                std = np.array([s[key][1] for s in rows])
                ax.plot(ua, mean, style, marker="o", color=color, label=label)
                ax.fill_between(ua, mean - std, mean + std, color=color, alpha=0.15)
            rate.plot(
                ua,
                [s["mpc_failures_per_run"] / steps for s in rows],
                ":",
                marker="s",
                color=COLORS[name],
                alpha=0.6,
                label=f"Deep MPC's failure rate ({projection}), right axis",
            )
        algorithm1 = result.algorithm1_ua_max.get(scale, np.nan)
        ax.axvline(algorithm1, color="gray", ls=":", label="Algorithm 1's $u^a_{max}$")
        ax.set_xlabel(r"learning authority $u^a_{max}$ [N]")
        ax.set_ylabel(r"tracking RMS $\|x - x^r\|$ (m, rad, m/s, rad/s)")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.set_title(f"disturbance × {scale:g}")
        rate.set_ylabel("share of samples the MPC failed")
        rate.set_ylim(-0.02, 1.02)
    handles, labels = [], []
    for source in (axes[0][-1], rate):
        h, label = source.get_legend_handles_labels()
        handles, labels = handles + h, labels + label
    fig.suptitle("The learning-authority trade-off")
    fig.subplots_adjust(
        left=0.8 / width, right=1 - (LEGEND_WIDTH + 0.6) / width, bottom=0.14, top=0.86
    )
    fig.legend(
        handles,
        labels,
        loc="upper left",
        bbox_to_anchor=(1 - LEGEND_WIDTH / width, 0.86),
        fontsize=8,
        frameon=False,
    )
    return fig
