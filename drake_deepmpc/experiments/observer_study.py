"""Tube MPC vs observer MPC vs Deep MPC, each scenario at its Algorithm 1
u^a_max, over seeds of x_0: the paper's plant with the exact state and with
measurement noise, a fast-varying disturbance (also with noise), a jump of
the disturbance, and repeated episodes (docs/observer.md).

``python -m drake_deepmpc.experiments.observer_study [--seeds S] [--steps T]
[--solver S] [--noise-fraction F] [--episodes K]`` prints the table of
tracking_rms (mean ± std over seeds) the doc quotes.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field

import numpy as np

from drake_deepmpc.config import replace
from drake_deepmpc.experiments.config import load_config, make_skid_steer
from drake_deepmpc.experiments.paper import run_episodes, with_estimated_authority
from drake_deepmpc.experiments.sweep import initial_state

#: (row label, controller name, changes to the controller config).
VARIANTS = (
    ("tube", "tube", {}),
    ("observer γ=1", "observer", {"gain": 1.0}),
    ("observer γ=0.5", "observer", {"gain": 0.5}),
    ("observer γ=0.3", "observer", {"gain": 0.3}),
    ("deep (paper)", "deep", {"projection": "paper"}),
    ("deep (l1)", "deep", {"projection": "l1"}),
)

#: The issue's fast-varying disturbance, h += 1.5·sin(12·x)·[1, −1]: a period
#: of 0.52 m of lane, and x moves about v_r·Ts = 0.04 m a sample, so this
#: part of h changes by up to 1.5·12·0.04 ≈ 0.7 N from one sample to the next.
FAST = {"disturbance_sine_amplitude": 1.5, "disturbance_sine_frequency": 12.0}
#: A jump of h by ±1.5 N (opposite on the tracks) halfway through T = 100.
JUMP = {"disturbance_jump": [1.5, -1.5], "disturbance_jump_sample": 50}


@dataclass
class Scenario:
    """One column: the model's changes, the noise and the episodes."""

    label: str
    model: dict = field(default_factory=dict)
    noise_fraction: float = 0.0  # σ per state as a share of X's half-width
    episodes: int = 1  # Deep MPC's; the table shows the last


def scenarios(noise_fraction=0.01, episodes=3):
    """The study's columns."""
    return (
        Scenario("paper"),
        Scenario(f"noise σ = {100 * noise_fraction:g} % of X", {}, noise_fraction),
        Scenario("fast h", FAST),
        Scenario("jump of h", JUMP),
        # The lag a filter costs on the fast h against the noise it removes.
        Scenario(f"fast h + noise {100 * noise_fraction:g} %", FAST, noise_fraction),
        Scenario(f"paper, episode {episodes}", {}, 0.0, episodes),
        Scenario(f"fast h, episode {episodes}", FAST, 0.0, episodes),
    )


def _variant(controller, changes):
    if "gain" in changes:
        return replace(
            controller, observer=replace(controller.observer, gain=changes["gain"])
        )
    if "projection" in changes:
        learning = replace(controller.learning, projection=changes["projection"])
        return replace(controller, learning=learning)
    return controller


def study(config, seeds, columns):
    """{scenario: {variant: [tracking_rms per seed]}} and {scenario: u^a_max}.

    Each scenario's u^a_max is Algorithm 1's on its plant (exact state). Tube
    and observer MPC keep nothing between episodes, so a repeated-episodes
    scenario runs them once: their K-th episode is the same run
    (tests/test_episodes.py).
    """
    table = {s.label: {label: [] for label, _, _ in VARIANTS} for s in columns}
    authority, estimated = {}, {}
    for scenario in columns:
        key = repr(sorted(scenario.model.items()))
        model_config = replace(config.model, **scenario.model)
        if key not in estimated:
            estimated[key], _ = with_estimated_authority(
                replace(config, model=model_config)
            )
        base_config = estimated[key]
        authority[scenario.label] = base_config.controller.learning_authority
        base = make_skid_steer(model_config)
        half_width = (np.asarray(base.state_upper) - np.asarray(base.state_lower)) / 2
        noise = (scenario.noise_fraction * half_width).tolist()
        spread = np.asarray(config.authority_estimation.initial_state_spread, float)
        for seed in seeds:
            controller = replace(
                base_config.controller,
                learning=replace(base_config.controller.learning, seed=seed),
            )
            x0 = initial_state(base, controller, seed, spread)
            for label, name, changes in VARIANTS:
                run_config = replace(
                    base_config,
                    model=replace(model_config, initial_state=x0.tolist()),
                    controller=_variant(controller, changes),
                    measurement_noise=noise if scenario.noise_fraction else [],
                    noise_seed=seed,
                )
                episodes = scenario.episodes if name == "deep" else 1
                runs = run_episodes(run_config, episodes, controllers=[name])
                table[scenario.label][label].append(
                    runs[-1][name].metrics["tracking_rms"]
                )
    return table, authority


def format_study(table, authority, seeds):
    """The table as Markdown; the best mean of each column in bold."""
    columns = list(table)
    lines = [
        f"tracking_rms, mean ± std over {len(seeds)} seeds of x_0; u^a_max "
        "(Algorithm 1 on each plant): "
        + ", ".join(f"{s} {authority[s]:.2f}" for s in columns),
        "",
        "| controller | " + " | ".join(columns) + " |",
        "|---|" + "---:|" * len(columns),
    ]
    best = {s: min(np.mean(v) for v in table[s].values()) for s in columns}
    for label, _, _ in VARIANTS:
        cells = []
        for s in columns:
            mean = np.mean(table[s][label])
            cell = f"{mean:.4f} ± {np.std(table[s][label]):.4f}"
            cells.append(f"**{cell}**" if mean == best[s] else cell)
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(prog=__spec__.name if __spec__ else None)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--steps", type=int)
    parser.add_argument("--solver")
    parser.add_argument("--noise-fraction", type=float, default=0.01)
    parser.add_argument("--episodes", type=int, default=3)
    args = parser.parse_args(argv)
    config = load_config()
    if args.steps:
        config = replace(config, steps=args.steps)
    if args.solver:
        mpc = replace(config.controller.mpc, solver=args.solver)
        config = replace(config, controller=replace(config.controller, mpc=mpc))
    seeds = tuple(range(args.seeds))
    table, authority = study(
        config, seeds, scenarios(args.noise_fraction, args.episodes)
    )
    print(format_study(table, authority, seeds))
    for scenario, rows in table.items():
        for label, values in rows.items():
            print(f"# {scenario} / {label}: " + " ".join(f"{v:.4f}" for v in values))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
