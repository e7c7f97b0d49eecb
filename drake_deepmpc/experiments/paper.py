"""The paper's §6 experiment: every controller on the same reference."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drake_deepmpc.checkpoint import (
    load_network,
    network_state,
    save_network,
    set_network_state,
)
from drake_deepmpc.closed_loop import (
    SimulationLog,
    build_closed_loop,
    is_continuous,
    set_initial_state,
    simulate,
)
from drake_deepmpc.config import replace
from drake_deepmpc.controllers import CONTROLLERS, build_oracle_mpc_controller
from drake_deepmpc.experiments.authority import algorithm1_report
from drake_deepmpc.experiments.config import ExperimentConfig
from drake_deepmpc.metrics import (
    closed_loop_metrics,
    hybrid_metrics,
    learning_metrics,
    observer_metrics,
)
from drake_deepmpc.validation import require
from drake_deepmpc.world.noisy_sensor import NoisySensor

#: The controllers with a learned map, which an episode hands to the next.
LEARNING_CONTROLLERS = ("deep", "hybrid")
#: What :func:`run_controller` builds: :data:`CONTROLLERS` and a study's
#: lower bound, u^a = −h(x_t) from the true plant.
BUILDERS = {**CONTROLLERS, "oracle": build_oracle_mpc_controller}


@dataclass
class RunResult:
    """One controller's run: its log, metrics and reference x^r_0..x^r_T, and
    the governor's plan from x_0 (which another controller may reuse)."""

    name: str
    log: SimulationLog
    metrics: dict
    reference_states: np.ndarray
    reference_plan: object = None
    projection: object = None  # Deep MPC's output-layer projection
    # Deep MPC's learned network at the end (checkpoint.network_state).
    network: dict | None = None


def run_controller(
    name,
    model,
    controller_config,
    steps,
    progress=False,
    load_from=None,
    save_to=None,
    realtime=False,
    deadline=None,
    reference_plan=None,
    measurement_noise=None,
    noise_seed=0,
    plant=None,
    start_network=None,
    targets=None,
) -> RunResult:
    """Builds controller ``name`` (one of :data:`BUILDERS`), closes the loop
    on ``model``'s plant and runs ``steps`` samples with the
    Simulator (with a progress bar on stderr if ``progress``).

    Args:
        name: The controller, a key of :data:`BUILDERS`.
        model: The controller's model.
        controller_config: The controller's
            :class:`~drake_deepmpc.config.ControllerConfig`.
        steps: The number of samples.
        progress: Whether to show a progress bar on stderr.
        load_from: Deep MPC only: start from a network saved by
            :func:`~drake_deepmpc.checkpoint.save_network` in this file.
        save_to: Deep MPC only: save the learned network to this file.
        start_network: Deep or hybrid MPC: start from this network, e.g. the
            ``network`` of an earlier :class:`RunResult` (instead of
            ``load_from``).
        realtime: Pace the simulation at the wall clock.
        deadline: The budget [s] of a sample's computation (None: Ts).
        reference_plan: The governor's plan from x_0, if another controller
            on the same model and config has it.
        measurement_noise: σ per state of a :class:`NoisySensor` between
            the plant and the controller (None or empty: the exact state);
            the metrics are of the true state.
        noise_seed: The sensor's seed.
        plant: The true plant `System` for this run (None: eq. (1) with the
            model's h); a continuous one gets a controller built with
            ``continuous_plant=True``.
        targets: Set-point changes for the controller's ``target`` input,
            as :func:`~drake_deepmpc.closed_loop.build_closed_loop` takes
            them (None: the model's x^s throughout).
    """
    controller_config = controller_config.resolved(model)
    controller = BUILDERS[name](
        model,
        controller_config,
        name=f"{name}_mpc_controller",
        reference_plan=reference_plan,
        continuous_plant=is_continuous(plant),
    )
    sensor = None
    if measurement_noise is not None and len(measurement_noise):
        sensor = NoisySensor(model.time_step, measurement_noise, noise_seed)
    loop = build_closed_loop(
        model, controller, plant=plant, sensor=sensor, targets=targets
    )
    context = loop.diagram.CreateDefaultContext()
    set_initial_state(loop, context, model.initial_state)
    if load_from is not None:
        load_network(load_from, loop.controller, context)
    if start_network is not None:
        set_network_state(loop.controller, context, start_network)
    log = simulate(
        loop,
        steps,
        context,
        progress=name if progress else None,
        realtime=realtime,
        deadline=deadline,
    )
    if save_to is not None:
        save_network(save_to, loop.controller, log.context)
    governor = loop.controller.governor()
    governor_context = governor.GetMyContextFromRoot(log.context)
    n = model.num_states
    final_reference = governor.preview(governor_context)[0][0]
    reference = np.vstack([log["state_reference"][:, :n], final_reference])
    plan = governor.get_plan(governor_context)
    # A scheduled run ends at its last set-point, not the model's.
    setpoint = log["target"][-1] if "target" in log.signals else None
    metrics = closed_loop_metrics(model, log, reference, plan.cost, deadline, setpoint)
    layer = getattr(loop.controller, "layer", None)
    projection = layer().projection if layer else None
    network = None
    if layer is not None:
        metrics |= learning_metrics(
            log, controller_config.learning_authority, projection
        )
        network = network_state(loop.controller, log.context)
    if hasattr(loop.controller, "hybrid"):
        metrics |= hybrid_metrics(log)
    elif hasattr(loop.controller, "observer"):
        metrics |= observer_metrics(log, controller_config.learning_authority)
    return RunResult(
        name, log, metrics, reference, governor.default_plan, projection, network
    )


def run_episodes(
    config: ExperimentConfig,
    episodes=1,
    controllers=None,
    progress=False,
    load_network_from=None,
    save_network_to=None,
    realtime=False,
    model=None,
):
    """Runs each controller (default: all of :data:`CONTROLLERS`) ``episodes``
    times on the same scenario (x_0, reference, plant, noise). Deep MPC starts
    each episode from the network (hidden layers, K, replay buffer) it
    learned in the one before, the first from the network file
    ``load_network_from`` if given, and saves the last episode's network to
    ``save_network_to`` when given. Tube and observer MPC keep nothing
    between episodes, so their episodes are the same run again. ``model`` is
    ``config.model.make_model()`` if the caller has built it already.

    Args:
        config: The :class:`~drake_deepmpc.experiments.config.ExperimentConfig`.
        episodes: The number of episodes, >= 1.
        controllers: The controllers' names (keys of :data:`BUILDERS`), or
            None for all of :data:`CONTROLLERS`.
        progress: Whether to show a progress bar on stderr.
        load_network_from: A network file for Deep MPC's first episode, or None.
        save_network_to: Where to save Deep MPC's last network, or None.
        realtime: Pace the simulation at the wall clock.
        model: ``config``'s model if already built, or None.

    Raises:
        ValueError: naming ``episodes`` when it is below 1, or the config's
            first invalid field.

    Returns:
        A list of ``episodes`` dicts name -> :class:`RunResult`.
    """
    config.validate()
    require(episodes >= 1, "episodes", episodes, "an integer >= 1")
    model = config.model.make_model() if model is None else model
    config = replace(config, controller=config.controller.resolved(model))
    runs = [{} for _ in range(episodes)]
    plan = None
    for name in controllers or CONTROLLERS:
        network = None
        for k, results in enumerate(runs):
            options = {}
            if name in LEARNING_CONTROLLERS:
                options = {"start_network": network}
            if name == "deep":
                options |= {
                    "load_from": load_network_from if k == 0 else None,
                    "save_to": save_network_to if k == episodes - 1 else None,
                }
            results[name] = run_controller(
                name,
                model,
                config.controller,
                config.steps,
                progress,
                realtime=realtime,
                deadline=config.deadline,
                reference_plan=plan,
                measurement_noise=config.measurement_noise,
                noise_seed=config.noise_seed,
                plant=config.model.make_plant(model),
                targets=config.targets or None,
                **options,
            )
            plan = results[name].reference_plan
            network = results[name].network
    return runs


def episode_metrics(config, name, episodes):
    """The metrics of each of ``episodes`` episodes of controller ``name``
    (:func:`run_episodes`). A controller that keeps nothing between episodes
    runs once: its one run is every episode's.

    Args:
        config: The :class:`~drake_deepmpc.experiments.config.ExperimentConfig`.
        name: The controller, a key of :data:`BUILDERS`.
        episodes: The number of episodes.
    """
    count = episodes if name in LEARNING_CONTROLLERS else 1
    metrics = [run[name].metrics for run in run_episodes(config, count, [name])]
    return metrics + metrics[-1:] * (episodes - count)


def episode_results(runs):
    """The runs of :func:`run_episodes` as one dict: name -> result for one
    episode, ``<name>_episode_<k>`` (k = 1..K) -> result for K > 1.

    Args:
        runs: What :func:`run_episodes` returns.
    """
    if len(runs) == 1:
        return dict(runs[0])
    return {
        f"{name}_episode_{k}": results[name]
        for name in runs[0]
        for k, results in enumerate(runs, start=1)
    }


def run_experiment(
    config: ExperimentConfig,
    controllers=None,
    out_dir=None,
    progress=False,
    load_network_from=None,
    save_network_to=None,
    realtime=False,
):
    """One episode of :func:`run_episodes` and, if ``out_dir`` is given,
    ``metrics.json``, one ``<name>.npz`` log per controller and the figures
    there. With ``realtime`` the runs are paced at the wall clock.

    Args:
        config: The :class:`~drake_deepmpc.experiments.config.ExperimentConfig`.
        controllers: The controllers' names, or None for all of
            :data:`CONTROLLERS`.
        out_dir: The directory of the results, or None to write nothing.
        progress: Whether to show a progress bar on stderr.
        load_network_from: A network file Deep MPC starts from, or None.
        save_network_to: Where to save Deep MPC's learned network, or None.
        realtime: Pace the simulation at the wall clock.

    Returns:
        A dict name -> :class:`RunResult`.
    """
    model = config.model.make_model()
    config = replace(config, controller=config.controller.resolved(model))
    (results,) = run_episodes(
        config,
        1,
        controllers,
        progress,
        load_network_from,
        save_network_to,
        realtime,
        model,
    )
    if out_dir is not None:
        write_results(
            model,
            results,
            Path(out_dir),
            config.controller.learning_authority,
        )
    return results


def with_estimated_authority(config: ExperimentConfig, model=None):
    """``config`` with u^a_max from Algorithm 1 (see
    :func:`with_algorithm1_report`).

    Args:
        config, model: As for :func:`with_algorithm1_report`.

    Returns:
        (new config, w_max).
    """
    config, report = with_algorithm1_report(config, model)
    return config, report.w_max


def with_algorithm1_report(config: ExperimentConfig, model=None):
    """``config`` with u^a_max from Algorithm 1 on tube-MPC runs of the true
    plant, times ``config.authority_estimation.margin`` (see
    :func:`~drake_deepmpc.experiments.authority.algorithm1_report`, which
    warns when the model error is largely unmatched); ``model`` is
    ``config.model.make_model()`` if the caller has built it.

    Args:
        config: The :class:`~drake_deepmpc.experiments.config.ExperimentConfig`.
        model: ``config``'s model if already built, or None.

    Returns:
        (new config, the :class:`DisturbanceReport` of the runs).
    """
    model = config.model.make_model() if model is None else model
    estimation = config.authority_estimation
    report = algorithm1_report(
        model, config.controller, estimation, config.model.make_plant(model)
    )
    controller = replace(
        config.controller, learning_authority=report.ua_max * estimation.margin
    )
    return replace(config, controller=controller), report


def write_results(model, results, out_dir: Path, ua_max, figures_of=None):
    """Writes ``metrics.json``, ``<name>.npz`` logs and the PNG figures (of
    ``figures_of``, results keyed by controller name; None: ``results``).

    Args:
        model: The controllers' model.
        results: name -> :class:`RunResult`.
        out_dir: The directory (made if missing).
        ua_max: u^a_max, drawn in the learning figure.
        figures_of: name -> :class:`RunResult` for the figures, or None.
    """
    from drake_deepmpc.plotting import save_figures

    out_dir.mkdir(parents=True, exist_ok=True)
    metrics = {name: r.metrics for name, r in results.items()}
    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    for name, r in results.items():
        r.log.save(out_dir / f"{name}.npz")
    save_figures(model, figures_of or results, out_dir, ua_max)


def format_table(results) -> str:
    """The numeric metrics of each controller side by side, as plain text,
    then each controller's solver statuses.

    Args:
        results: name -> :class:`RunResult`.
    """
    names = list(results)
    pairs = (pair for name in names for pair in results[name].metrics.items())
    # The numeric metrics once each, in the order the controllers report them.
    keys = list(dict.fromkeys(k for k, v in pairs if not isinstance(v, dict)))
    width = max(len(k) for k in keys)
    lines = [f"{'metric':<{width}}" + "".join(f"{n:>14}" for n in names)]
    for key in keys:
        cells = []
        for name in names:
            value = results[name].metrics.get(key)
            cells.append(f"{'-':>14}" if value is None else f"{value:>14.6g}")
        lines.append(f"{key:<{width}}" + "".join(cells))
    for name in names:
        statuses = results[name].metrics.get("mpc_statuses", {})
        counts = ", ".join(f"{status} ×{n}" for status, n in statuses.items())
        lines.append(f"{name} MPC solver statuses: {counts}")
    return "\n".join(lines)
