"""Where learning earns its keep: tube, observer, Deep, hybrid and oracle MPC
on the skid-steer, each family tuned with the same budget on tuning seeds
and reported on held-out seeds that no choice has seen (docs/observer.md).

The procedure and its grids are declared here, before any run on
:data:`HELD_OUT_SEEDS` (how the grids came to be, from earlier studies and
tuning-seed runs: docs/observer.md):

1. **Tuning, per scenario.** On :data:`TUNING_SEEDS` each family runs its
   :func:`candidates` (:data:`GRID_SIZE` each for the observer, Deep MPC and
   the hybrid; with the estimator tube MPC and the oracle choose its Q too)
   for :data:`TUNING_EPISODES` episodes (fewer if the scenario has fewer);
   the lowest mean tracking_rms of the last episode picks. Deep MPC's
   structure (:data:`DEEP_STRUCTURE`) is fixed, so its candidates are its
   adaptation rates alone. An observer keeps nothing between episodes, so
   its one run stands for each of them.
2. **Report, on held-out seeds** (:data:`HELD_OUT_SEEDS`: other x_0,
   networks and noise; fresh, used by no development run): every family's
   pick, tube MPC (no u^a) and the oracle (u^a = −h(x_t)), each scenario's
   episodes.

A noise column runs each family without and with the
:class:`~drake_deepmpc.systems.state_estimator.ExtendedKalmanFilter` with its
disturbance state (R the sensor's, Q = q²·diag(half-width of X)² with q from
the family's candidates, d's σ :data:`DISTURBANCE_STD`).

``python -m drake_deepmpc.experiments.fair_study [--jobs J | --scheduler
ADDRESS] [--frequencies] [--out DIR]`` prints the picks, the table (the last
episode; ratios to the best observer) and its wall time, and writes the
learning curves of the scenarios of more than :data:`TUNING_EPISODES`
episodes (``learning_curves.png``) and the numbers (``fair_study.json``).
"""

import argparse
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from drake_deepmpc.config import replace
from drake_deepmpc.experiments.config import load_config
from drake_deepmpc.experiments.paper import (
    LEARNING_CONTROLLERS,
    episode_metrics,
    run_episodes,
    with_algorithm1_report,
)
from drake_deepmpc.experiments.sweep import default_executor, seeded_start

#: The seeds of the earlier studies' development and reports: retired.
DEVELOPMENT_SEEDS = (0, 1, 2, 3, 4)
TUNING_SEEDS = (100, 101)
#: Fresh seeds: no development run, test or earlier study used them.
HELD_OUT_SEEDS = (900, 901, 902, 903, 904)
TUNING_EPISODES = 3
#: Deep MPC's options besides θ, and the hybrid map's: the earlier study's
#: stage-1 pick on the paper task's tuning seeds (deep_mpc_tuned.yaml), and
#: a replay buffer of two episodes' samples (p̄ = 2T; the default 40 forgets
#: the lane after a few episodes: docs/observer.md, development seeds).
DEEP_STRUCTURE = (
    ("buffer_capacity", 200),
    ("handover", "continuous"),
    ("labels", "output"),
    ("projection", "l1"),
    ("training_target", "joint"),
)
#: Candidates per tuned family (observer, Deep, hybrid) in every column.
GRID_SIZE = 6
#: The estimator's process noise, q times X's half-width per sample.
PROCESS_FRACTIONS = (0.01, 0.03)
#: σ_d of the estimator's disturbance state per sample [N], 1 % of the
#: skid-steer's input half-width: the least sum of the families' best
#: tuning-seed scores over σ_d ∈ {0.03, 0.1, 0.3, 1} (docs/observer.md).
DISTURBANCE_STD = 0.1
#: The observer's γ and Deep MPC's θ, without and with the estimator; with
#: it each is tried at every q of :data:`PROCESS_FRACTIONS`.
_OBSERVER_GAINS = {False: (1.0, 0.7, 0.5, 0.3, 0.2, 0.1), True: (0.5, 0.2, 0.1)}
_ADAPTATION_RATES = {False: (0.1, 0.3, 0.5, 0.7, 0.8, 0.9), True: (0.1, 0.3, 0.6)}
#: Each family's candidates, (θ or None, γ or None), GRID_SIZE each either
#: way. The hybrid's k-th pairs Deep MPC's k-th θ with the observer's k-th
#: γ (both ascending): from slow learning on a slow observer, where either
#: parent is best under noise, to the fast end of both.
GAINS = {
    e: {
        "observer": [(None, g) for g in _OBSERVER_GAINS[e]],
        "deep": [(r, None) for r in _ADAPTATION_RATES[e]],
        "hybrid": list(zip(sorted(_ADAPTATION_RATES[e]), sorted(_OBSERVER_GAINS[e]))),
    }
    for e in (False, True)
}
#: The fast-varying h: a period of 0.52 m of lane, about 13 samples at v_r.
FAST = {"disturbance_sine_amplitude": 1.5, "disturbance_sine_frequency": 12.0}
JUMP = {"disturbance_jump": [1.5, -1.5], "disturbance_jump_sample": 50}
#: The spatial frequencies ω [rad/m] of ``--frequencies`` (a = 1.5 N).
FREQUENCIES = (0.0, 4.0, 8.0, 12.0, 20.0, 30.0, 40.0)
#: The noise columns: σ per state, a share of X's half-width.
NOISE_FRACTIONS = (0.01, 0.03, 0.05, 0.10)


@dataclass(frozen=True)
class Scenario:
    """One column of the table."""

    label: str
    model: dict = field(default_factory=dict)  # SkidSteerConfig changes
    noise_fraction: float = 0.0  # σ per state, a share of X's half-width
    episodes: int = TUNING_EPISODES  # reported: the last
    # Generalization: learn ``episodes`` on the seed's x_0, then one episode
    # from the mirrored start (y, θ, ω negated): a new lane.
    new_lane: bool = False
    estimator: bool = False  # the EKF between the sensor and the controller


SCENARIOS = (
    Scenario("paper", episodes=10),
    Scenario("fast h (ω = 12)", FAST, episodes=10),
    *(
        Scenario(
            f"noise {100 * f:g} %{' + EKF' * ekf}", noise_fraction=f, estimator=ekf
        )
        for f in NOISE_FRACTIONS
        for ekf in (False, True)
    ),
    Scenario("input delay 1 sample", {"input_delay": 1}),
    Scenario("input lag τ = 0.1 s", {"input_lag": 0.1}),
    Scenario("jump of h", JUMP),
    Scenario("new lane", episodes=5, new_lane=True),
)

#: The controller families, each run by its controller's name.
FAMILIES = ("tube", "oracle", "observer", "deep", "hybrid")


def candidates(family, estimator):
    """The options ``family`` is tuned over: (learning changes, observer
    gain, q), the grids of :data:`GAINS` (the paper's γ = 1 and no learning
    changes where a family has no such choice).

    Args:
        family: A controller family of :data:`FAMILIES`.
        estimator: Whether the scenario puts the EKF before the controller.
    """
    grid = GAINS[estimator].get(family, [(None, None)])
    fractions = PROCESS_FRACTIONS if estimator else (0.0,)
    options = []
    for rate, gain in grid:
        learning = ()
        if family in LEARNING_CONTROLLERS:
            learning = tuple(sorted(dict(DEEP_STRUCTURE, adaptation_rate=rate).items()))
        options += [(learning, 1.0 if gain is None else gain, q) for q in fractions]
    return options


@dataclass(frozen=True)
class Task:
    """One run of one family on one scenario and seed (the executor's unit)."""

    scenario: Scenario
    family: str
    seed: int
    learning: tuple = ()  # learning-config changes, as sorted items
    gain: float = 1.0  # observer.gain (the observer's, the hybrid's)
    episodes: int = 1
    process_fraction: float = 0.0  # the estimator's q (with scenario.estimator)


def _with_options(controller, task, half_width, num_inputs):
    """``controller`` with ``task``'s learning, γ and estimator (R the
    sensor's σ², Q = (q·half-width)², d's σ :data:`DISTURBANCE_STD`)."""
    changes = {}
    if task.scenario.estimator:
        changes["estimator"] = replace(
            controller.estimator,
            kind="ekf_disturbance",
            measurement_std=(task.scenario.noise_fraction * half_width).tolist(),
            process_std=(task.process_fraction * half_width).tolist(),
            disturbance_std=[DISTURBANCE_STD] * num_inputs,
        )
    return replace(
        controller,
        learning=replace(controller.learning, seed=task.seed, **dict(task.learning)),
        observer=replace(controller.observer, gain=task.gain),
        **changes,
    )


def run_task(config, task: Task):
    """tracking_rms of each episode of ``task`` (a pure function of its
    arguments; see :func:`~drake_deepmpc.experiments.paper.episode_metrics`).

    Args:
        config: The scenario's experiment config (its u^a_max set).
        task: The run.
    """
    scenario = task.scenario
    scenario_config = replace(config, model=replace(config.model, **scenario.model))
    base = scenario_config.model.make_model()
    half_width = (np.asarray(base.state_upper) - np.asarray(base.state_lower)) / 2
    noise = scenario.noise_fraction * half_width
    controller = _with_options(config.controller, task, half_width, base.num_inputs)
    run_config = seeded_start(scenario_config, controller, task.seed)
    run_config = replace(
        run_config,
        measurement_noise=noise.tolist() if scenario.noise_fraction else [],
        noise_seed=task.seed,
    )
    name = task.family
    if scenario.new_lane:
        learned = task.episodes if name in LEARNING_CONTROLLERS else 0
        return [_new_lane(run_config, name, learned)]
    return [m["tracking_rms"] for m in episode_metrics(run_config, name, task.episodes)]


def _new_lane(config, name, episodes):
    """tracking_rms from the mirrored x_0 after ``episodes`` on x_0."""
    network = None
    if episodes:
        runs = run_episodes(config, episodes, controllers=[name])
        network = runs[-1][name].network
    mirrored = np.asarray(config.model.initial_state) * [1, -1, -1, 1, -1]
    lane = replace(config, model=replace(config.model, initial_state=mirrored.tolist()))
    return _episode_from(lane, name, network)


def _episode_from(config, name, network):
    from drake_deepmpc.experiments.paper import run_controller

    model = config.model.make_model()
    result = run_controller(
        name,
        model,
        config.controller,
        config.steps,
        deadline=config.deadline,
        measurement_noise=config.measurement_noise,
        noise_seed=config.noise_seed,
        plant=config.model.make_plant(model),
        start_network=network,
    )
    return result.metrics["tracking_rms"]


def _run_all(jobs, executor):
    """run_task of every (config, task) in ``jobs``, all submitted at once."""
    if executor is None:
        return [run_task(config, task) for config, task in jobs]
    futures = [executor.submit(run_task, config, task) for config, task in jobs]
    return [future.result() for future in futures]


def tuned_families(scenario):
    """The families tuned on ``scenario``: the observer, Deep MPC and the
    hybrid; with the estimator tube MPC and the oracle too (its Q).

    Args:
        scenario: A :class:`Scenario`.
    """
    if scenario.estimator:
        return FAMILIES
    return ("observer", "deep", "hybrid")


def tune(config_of, scenarios, executor=None):
    """Stage 1: {scenario label: {family: (learning, gain, q)}}, the option of
    least mean last-episode tracking_rms on :data:`TUNING_SEEDS` (the first
    candidate on a tie), every scenario's tuning runs at once.

    Args:
        config_of: {scenario label: its experiment config}.
        scenarios: The scenarios (:class:`Scenario`).
        executor: A ``concurrent.futures`` executor, or None to run serially.

    Returns:
        (the picks, {(label, family, option): score}).
    """
    jobs, keys = [], []
    for scenario in scenarios:
        episodes = min(scenario.episodes, TUNING_EPISODES)
        for family in tuned_families(scenario):
            for option in candidates(family, scenario.estimator):
                for seed in TUNING_SEEDS:
                    task = Task(
                        scenario, family, seed, *option[:2], episodes, option[2]
                    )
                    jobs.append((config_of[scenario.label], task))
                    keys.append((scenario.label, family, option))
    scores = {}
    for key, result in zip(keys, _run_all(jobs, executor)):
        scores.setdefault(key, []).append(result[-1])
    scores = {key: float(np.mean(values)) for key, values in scores.items()}
    picks = {s.label: {f: ((), 1.0, 0.0) for f in FAMILIES} for s in scenarios}
    best = {}
    for (label, family, option), score in scores.items():
        if score < best.get((label, family), np.inf):
            best[(label, family)] = score
            picks[label][family] = option
    return picks, scores


def report(config_of, scenarios, picks, executor=None):
    """Stage 2: {scenario label: {family: (held-out seeds, episodes) array of
    tracking_rms}}, every run at once.

    Args:
        config_of: {scenario label: its experiment config}.
        scenarios: The scenarios (:class:`Scenario`).
        picks: Stage 1's picks, as :func:`tune` returns them.
        executor: A ``concurrent.futures`` executor, or None to run serially.
    """
    jobs = [
        (
            config_of[s.label],
            Task(s, family, seed, learning, gain, s.episodes, q),
        )
        for s in scenarios
        for family, (learning, gain, q) in picks[s.label].items()
        for seed in HELD_OUT_SEEDS
    ]
    tables = {}
    for (_, task), result in zip(jobs, _run_all(jobs, executor)):
        family = tables.setdefault(task.scenario.label, {})
        family.setdefault(task.family, []).append(result)
    return {
        label: {f: np.array(rows) for f, rows in table.items()}
        for label, table in tables.items()
    }


def study_config():
    """The paper's experiment at Algorithm 1's u^a_max, real-time solver."""
    config = load_config()
    mpc = replace(config.controller.mpc, solver="daqp")
    return replace(config, controller=replace(config.controller, mpc=mpc))


def _authority(config, scenario):
    """Each scenario at Algorithm 1's u^a_max on its own plant."""
    model = replace(config.model, **scenario.model)
    return with_algorithm1_report(replace(config, model=model))[0]


def run_study(scenarios=SCENARIOS, executor=None, config=None):
    """Stages 1 and 2 for every scenario (``config``: :func:`study_config`).

    Args:
        scenarios: The scenarios (:class:`Scenario`), the table's columns.
        executor: A ``concurrent.futures`` executor, or None to run serially.
        config: The base experiment config, or None.

    Returns:
        ({(label, family, option): tuning score},
        {scenario label: (picks, table, u^a_max)}).
    """
    config = study_config() if config is None else config
    plants = {}  # Algorithm 1 once per plant: the noise columns share one

    def configured(scenario):
        key = repr(sorted(scenario.model.items()))
        if key not in plants:
            plants[key] = _authority(config, scenario)
        return plants[key]

    config_of = {s.label: configured(s) for s in scenarios}
    picks, scores = tune(config_of, scenarios, executor)
    tables = report(config_of, scenarios, picks, executor)
    return scores, {
        s.label: (
            picks[s.label],
            tables[s.label],
            config_of[s.label].controller.learning_authority,
        )
        for s in scenarios
    }


def format_table(results):
    """Markdown: per scenario the last episode, mean ± std over the held-out
    seeds, and its ratio to the best observer (the observer's pick).

    Args:
        results: The second result of :func:`run_study`.
    """
    families = list(FAMILIES)
    lines = [
        "| scenario (episode) | u^a_max | "
        + " | ".join(families)
        + " | deep / observer | hybrid / observer |",
        "|---|---:|" + "---:|" * (len(families) + 2),
    ]
    for label, (_, table, ua_max) in results.items():
        last = {f: table[f][:, -1] for f in families}
        episodes = table["deep"].shape[1]
        cells = [f"{last[f].mean():.4f} ± {last[f].std():.4f}" for f in families]
        observer = last["observer"].mean()
        ratios = [f"{last[f].mean() / observer:.2f}" for f in ("deep", "hybrid")]
        lines.append(
            f"| {label} ({episodes}) | {ua_max:.2f} | "
            + " | ".join(cells + ratios)
            + " |"
        )
    return "\n".join(lines)


def format_picks(results):
    """One line per scenario: each tuned family's pick.

    Args:
        results: The second result of :func:`run_study`.
    """
    lines = [f"Deep MPC's structure (fixed): {dict(DEEP_STRUCTURE)}"]
    for label, (picks, _, _) in results.items():
        parts = []
        for family, (learning, gain, q) in picks.items():
            words = []
            if learning:
                words.append(f"θ = {dict(learning)['adaptation_rate']:g}")
            if family in ("observer", "hybrid"):
                words.append(f"γ = {gain:g}")
            if q:
                words.append(f"q = {q:g}")
            if words:
                parts.append(f"{family} {', '.join(words)}")
        lines.append(f"{label}: " + "; ".join(parts))
    return "\n".join(lines)


def plot_learning_curves(results, path):
    """tracking_rms against episode, mean ± std over the held-out seeds, one
    band per family, one panel per scenario of more episodes than the
    tuning ran. An oracle that cancels h exactly (rms at rounding level) has
    no place on the log axis and is left out.

    Args:
        results: The second result of :func:`run_study`.
        path: The figure's file.
    """
    import matplotlib.pyplot as plt

    from drake_deepmpc.plotting import COLORS

    shown = {
        k: v for k, v in results.items() if v[1]["deep"].shape[1] > TUNING_EPISODES
    }
    if not shown:
        return
    fig, axes = plt.subplots(
        1, len(shown), figsize=(5 * len(shown), 3.6), squeeze=False
    )
    for ax, (label, (_, table, _)) in zip(axes[0], shown.items()):
        for family, values in table.items():
            if values.mean() < 1e-9:
                continue
            episodes = np.arange(1, values.shape[1] + 1)
            mean, std = values.mean(axis=0), values.std(axis=0)
            ax.semilogy(episodes, mean, color=COLORS.get(family), label=family)
            ax.fill_between(episodes, mean - std, mean + std, color=COLORS.get(family),
                            alpha=0.2)  # fmt: skip
        ax.set_title(label)
        ax.set_xlabel("episode")
        ax.grid(alpha=0.3, which="both")
    axes[0, 0].set_ylabel("tracking_rms")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _json(scores, results):
    return {
        "held_out_seeds": list(HELD_OUT_SEEDS),
        "tuning_seeds": list(TUNING_SEEDS),
        "tuning_scores": [
            [label, family, dict(option[0]), option[1], option[2], score]
            for (label, family, option), score in scores.items()
        ],
        "scenarios": {
            label: {
                "ua_max": ua_max,
                "picks": {f: [dict(o), g, q] for f, (o, g, q) in picks.items()},
                "tracking_rms": {f: v.tolist() for f, v in table.items()},
            }
            for label, (picks, table, ua_max) in results.items()
        },
    }


def frequency_scenarios():
    """``--frequencies``: the fast h at each ω of :data:`FREQUENCIES`."""
    return tuple(
        Scenario(
            f"ω = {omega:g}",
            {"disturbance_sine_amplitude": 1.5, "disturbance_sine_frequency": omega},
        )
        for omega in FREQUENCIES
    )


def main(argv=None):
    """The study's command line (``python -m drake_deepmpc.experiments.fair_study
    --help``); returns the exit status.

    Args:
        argv: The arguments, or None for ``sys.argv[1:]``.
    """
    parser = argparse.ArgumentParser(prog=__spec__.name if __spec__ else None)
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--jobs", type=int, default=2)
    where.add_argument("--scheduler", metavar="ADDRESS", help="a Dask scheduler")
    parser.add_argument(
        "--frequencies", action="store_true",
        help="the sweep of h's spatial frequency ω instead of the scenarios",
    )  # fmt: skip
    parser.add_argument("--out", default="results/fair_study")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    scenarios = frequency_scenarios() if args.frequencies else SCENARIOS
    if args.scheduler:
        from distributed import Client

        with Client(args.scheduler) as client:
            scores, results = run_study(scenarios, client.get_executor())
        workers = f"the Dask cluster at {args.scheduler}"
    elif args.jobs > 1:
        with default_executor(args.jobs) as executor:
            scores, results = run_study(scenarios, executor)
        workers = f"{args.jobs} workers"
    else:
        scores, results = run_study(scenarios)
        workers = "1 process"
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "fair_study.json").write_text(
        json.dumps(_json(scores, results), indent=1) + "\n"
    )
    plot_learning_curves(results, out / "learning_curves.png")
    print(format_picks(results))
    print(format_table(results))
    print(f"wall time {time.perf_counter() - start:.0f} s on {workers}; "
          f"wrote {out}/fair_study.json and learning_curves.png")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
