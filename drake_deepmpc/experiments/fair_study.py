"""Where learning earns its keep: tube, observer, Deep, hybrid and oracle MPC
on the skid-steer, every family tuned with the same budget on tuning seeds
and reported on held-out seeds (docs/observer.md).

The procedure, declared before any number is seen:

1. **Structure, on the paper's task.** Deep MPC's options (:data:`DEEP_GRID`:
   θ, labels, training target, hand-over, projection; 32 configurations)
   run :data:`TUNING_EPISODES` episodes on each of :data:`TUNING_SEEDS`; the
   lowest mean tracking_rms of the last episode picks them. The hybrid takes
   Deep's pick for its map.
2. **Gains, per scenario.** On the same tuning seeds of each scenario the
   observer picks γ from :data:`OBSERVER_GAINS`, Deep MPC its θ from
   :data:`DEEP_RATES`, the hybrid its map's θ and its observer's γ from
   :data:`HYBRID_RATES` × :data:`HYBRID_GAINS` (the last of up to
   :data:`TUNING_EPISODES` episodes; the observer's one run).
3. **Report, on held-out seeds** (:data:`HELD_OUT_SEEDS`, other x_0 and
   networks): every family's pick, tube MPC (no u^a) and the oracle
   (u^a = −h(x_t), the lower bound), each scenario's episodes.

``python -m drake_deepmpc.experiments.fair_study [--jobs J] [--frequencies]
[--out DIR]`` prints the picks, the table (the last episode; ratios to the
best observer) and its wall time, and writes the learning curves of the
scenarios of more than :data:`TUNING_EPISODES` episodes
(``learning_curves.png``) and the numbers (``fair_study.json``).
"""

import argparse
import itertools
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from drake_deepmpc.config import replace
from drake_deepmpc.experiments.config import load_config, make_skid_steer
from drake_deepmpc.experiments.paper import (
    LEARNING_CONTROLLERS,
    episode_metrics,
    run_episodes,
    with_estimated_authority,
)
from drake_deepmpc.experiments.sweep import default_executor, seeded_start

TUNING_SEEDS = (100, 101)
HELD_OUT_SEEDS = (0, 1, 2, 3, 4)
TUNING_EPISODES = 3
#: Deep MPC's declared grid (stage 1).
DEEP_GRID = {
    "adaptation_rate": (0.5, 0.9),
    "labels": ("output", "disturbance"),
    "training_target": ("features", "joint"),
    "handover": ("switch", "continuous"),
    "projection": ("paper", "l1"),
}
#: Stage 2's grids: 8 observer gains, 4 adaptation rates for Deep MPC (on
#: top of stage 1's 32 configurations), 3 × 4 (θ, γ) for the hybrid.
OBSERVER_GAINS = (1.0, 0.85, 0.7, 0.55, 0.4, 0.3, 0.2, 0.1)
DEEP_RATES = (0.1, 0.3, 0.5, 0.9)
HYBRID_RATES = (0.1, 0.5, 0.9)
HYBRID_GAINS = (1.0, 0.5, 0.3, 0.1)
#: The fast-varying h: a period of 0.52 m of lane, about 13 samples at v_r.
FAST = {"disturbance_sine_amplitude": 1.5, "disturbance_sine_frequency": 12.0}
JUMP = {"disturbance_jump": [1.5, -1.5], "disturbance_jump_sample": 50}
#: The spatial frequencies ω [rad/m] of ``--frequencies`` (a = 1.5 N).
FREQUENCIES = (0.0, 4.0, 8.0, 12.0, 20.0, 30.0, 40.0)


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


SCENARIOS = (
    Scenario("paper", episodes=10),
    Scenario("fast h (ω = 12)", FAST, episodes=10),
    Scenario("noise 1 %", noise_fraction=0.01),
    Scenario("noise 3 %", noise_fraction=0.03),
    Scenario("noise 5 %", noise_fraction=0.05),
    Scenario("input delay 1 sample", {"input_delay": 1}),
    Scenario("input lag τ = 0.1 s", {"input_lag": 0.1}),
    Scenario("jump of h", JUMP),
    Scenario("new lane", episodes=5, new_lane=True),
)

#: The controller families, each run by its controller's name.
FAMILIES = ("tube", "oracle", "observer", "deep", "hybrid")


def deep_grid():
    """Every configuration of :data:`DEEP_GRID`, as learning-config changes."""
    names = list(DEEP_GRID)
    return [
        dict(zip(names, values)) for values in itertools.product(*DEEP_GRID.values())
    ]


@dataclass(frozen=True)
class Task:
    """One run of one family on one scenario and seed (the executor's unit)."""

    scenario: Scenario
    family: str
    seed: int
    learning: tuple = ()  # learning-config changes, as sorted items
    gain: float = 1.0  # observer.gain (the observer's, the hybrid's)
    episodes: int = 1


def _with_learning(controller, seed, learning, gain):
    return replace(
        controller,
        learning=replace(controller.learning, seed=seed, **dict(learning)),
        observer=replace(controller.observer, gain=gain),
    )


def run_task(config, task: Task):
    """tracking_rms of each episode of ``task`` (a pure function of its
    arguments; see :func:`~drake_deepmpc.experiments.paper.episode_metrics`)."""
    scenario = task.scenario
    scenario_config = replace(config, model=replace(config.model, **scenario.model))
    controller = _with_learning(config.controller, task.seed, task.learning, task.gain)
    run_config = seeded_start(scenario_config, controller, task.seed)
    base = make_skid_steer(run_config.model)
    half_width = (np.asarray(base.state_upper) - np.asarray(base.state_lower)) / 2
    noise = (scenario.noise_fraction * half_width).tolist()
    run_config = replace(
        run_config,
        measurement_noise=noise if scenario.noise_fraction else [],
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
    from drake_deepmpc.experiments.config import make_model
    from drake_deepmpc.experiments.paper import run_controller
    from drake_deepmpc.world.plants import make_plant

    model = make_model(config.model)
    result = run_controller(
        name,
        model,
        config.controller,
        config.steps,
        deadline=config.deadline,
        measurement_noise=config.measurement_noise,
        noise_seed=config.noise_seed,
        plant=make_plant(config.model, model),
        start_network=network,
    )
    return result.metrics["tracking_rms"]


def _run_all(jobs, executor):
    """run_task of every (config, task) in ``jobs``, all submitted at once."""
    if executor is None:
        return [run_task(config, task) for config, task in jobs]
    futures = [executor.submit(run_task, config, task) for config, task in jobs]
    return [future.result() for future in futures]


def _picks(config_of, candidates, executor):
    """{(scenario label, family): the option of least mean last-episode
    tracking_rms on the tuning seeds} over ``candidates``, (scenario, family,
    (learning, gain), episodes) tuples."""
    jobs, keys = [], []
    for scenario, family, option, episodes in candidates:
        for seed in TUNING_SEEDS:
            task = Task(scenario, family, seed, option[0], option[1], episodes)
            jobs.append((config_of[scenario.label], task))
            keys.append((scenario.label, family, option))
    scores = {}
    for key, result in zip(keys, _run_all(jobs, executor)):
        scores.setdefault(key, []).append(result[-1])
    best, picks = {}, {}
    for (label, family, option), values in scores.items():
        score = float(np.mean(values))
        if score < best.get((label, family), np.inf):
            best[(label, family)], picks[(label, family)] = score, option
    return picks, {key: float(np.mean(v)) for key, v in scores.items()}


def tune_structure(config, executor=None):
    """Stage 1: Deep MPC's options on the paper task (see the module doc).

    Returns:
        (the pick, as sorted learning-config items; {pick: score})."""
    paper = Scenario("paper")
    candidates = [
        (paper, "deep", (tuple(sorted(changes.items())), 1.0), TUNING_EPISODES)
        for changes in deep_grid()
    ]
    picks, scores = _picks({"paper": config}, candidates, executor)
    return picks[("paper", "deep")][0], {k[2][0]: v for k, v in scores.items()}


def gain_options(structure):
    """Stage 2's grid per family: (learning changes, observer gain)."""
    return {
        "observer": [((), gain) for gain in OBSERVER_GAINS],
        "deep": [(_with_rate(structure, rate), 1.0) for rate in DEEP_RATES],
        "hybrid": [
            (_with_rate(structure, rate), gain)
            for rate in HYBRID_RATES
            for gain in HYBRID_GAINS
        ],
    }


def tune_gains(config_of, scenarios, structure, executor=None):
    """Stage 2: {scenario label: {family: (learning, gain)}}, every
    scenario's tuning runs at once."""
    options = gain_options(structure)
    candidates = [
        (scenario, family, option, min(scenario.episodes, TUNING_EPISODES))
        for scenario in scenarios
        for family, family_options in options.items()
        for option in family_options
    ]
    picks, _ = _picks(config_of, candidates, executor)
    untuned = {"tube": ((), 1.0), "oracle": ((), 1.0)}
    return {
        s.label: untuned | {f: picks[(s.label, f)] for f in options} for s in scenarios
    }


def _with_rate(structure, rate):
    changes = dict(structure) | {"adaptation_rate": rate}
    return tuple(sorted(changes.items()))


def report(config_of, scenarios, picks, executor=None):
    """{scenario label: {family: (held-out seeds, episodes) array of
    tracking_rms}}, every run at once."""
    jobs = [
        (config_of[s.label], Task(s, family, seed, learning, gain, s.episodes))
        for s in scenarios
        for family, (learning, gain) in picks[s.label].items()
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
    return with_estimated_authority(replace(config, model=model))[0]


def run_study(scenarios=SCENARIOS, executor=None):
    """Stage 1, then stages 2 and 3 for every scenario.

    Returns:
        (structure pick, its scores, {scenario label: (picks, table, u^a_max)}).
    """
    config = study_config()
    plants = {}  # Algorithm 1 once per plant: the noise columns share one

    def configured(scenario):
        key = repr(sorted(scenario.model.items()))
        if key not in plants:
            plants[key] = _authority(config, scenario)
        return plants[key]

    config_of = {s.label: configured(s) for s in scenarios}
    structure, scores = tune_structure(configured(Scenario("paper")), executor)
    picks = tune_gains(config_of, scenarios, structure, executor)
    tables = report(config_of, scenarios, picks, executor)
    return (
        structure,
        scores,
        {
            s.label: (
                picks[s.label],
                tables[s.label],
                config_of[s.label].controller.learning_authority,
            )
            for s in scenarios
        },
    )


def format_table(results):
    """Markdown: per scenario the last episode, mean ± std over the held-out
    seeds, and its ratio to the best observer (the observer's pick)."""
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


def format_picks(structure, results):
    """The picks of each stage as text, one line per stage and scenario."""
    lines = [f"stage 1 (paper task, seeds {TUNING_SEEDS}): Deep MPC {dict(structure)}"]
    for label, (picks, _, _) in results.items():
        rate = {f: dict(picks[f][0])["adaptation_rate"] for f in ("deep", "hybrid")}
        lines.append(
            f"stage 2, {label}: observer γ = {picks['observer'][1]:g}; Deep θ = "
            f"{rate['deep']:g}; hybrid θ = {rate['hybrid']:g}, γ = "
            f"{picks['hybrid'][1]:g}"
        )
    return "\n".join(lines)


def plot_learning_curves(results, path):
    """tracking_rms against episode, mean ± std over the held-out seeds, one
    band per family, one panel per scenario of more episodes than the
    tuning ran. An oracle that cancels h exactly (rms at rounding level) has
    no place on the log axis and is left out."""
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


def _json(structure, scores, results):
    return {
        "structure": dict(structure),
        "structure_scores": [[dict(k), v] for k, v in scores.items()],
        "scenarios": {
            label: {
                "ua_max": ua_max,
                "picks": {f: [dict(o), g] for f, (o, g) in picks.items()},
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
    --help``); returns the exit status."""
    parser = argparse.ArgumentParser(prog=__spec__.name if __spec__ else None)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument(
        "--frequencies", action="store_true",
        help="the sweep of h's spatial frequency ω instead of the scenarios",
    )  # fmt: skip
    parser.add_argument("--out", default="results/fair_study")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    scenarios = frequency_scenarios() if args.frequencies else SCENARIOS
    if args.jobs > 1:
        with default_executor(args.jobs) as executor:
            structure, scores, results = run_study(scenarios, executor)
    else:
        structure, scores, results = run_study(scenarios)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "fair_study.json").write_text(
        json.dumps(_json(structure, scores, results), indent=1) + "\n"
    )
    plot_learning_curves(results, out / "learning_curves.png")
    print(format_picks(structure, results))
    print(format_table(results))
    print(f"wall time {time.perf_counter() - start:.0f} s on {args.jobs} workers; "
          f"wrote {out}/fair_study.json and learning_curves.png")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
