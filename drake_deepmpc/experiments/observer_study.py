"""Tube MPC vs observer MPC vs Deep MPC at Algorithm 1's u^a_max, over seeds
of x_0, with and without measurement noise (docs/observer.md).

``python -m drake_deepmpc.experiments.observer_study [--seeds S] [--steps T]
[--solver S] [--noise-fraction F]`` prints the table of tracking_rms
(mean ± std over seeds) the doc quotes.
"""

from __future__ import annotations

import argparse

import numpy as np

from drake_deepmpc.config import replace
from drake_deepmpc.experiments.config import load_config, make_skid_steer
from drake_deepmpc.experiments.paper import run_controller, with_estimated_authority
from drake_deepmpc.experiments.sweep import initial_state

#: (row label, controller name, changes to the controller config).
VARIANTS = (
    ("tube", "tube", {}),
    ("observer γ=1", "observer", {"gain": 1.0}),
    ("observer γ=0.3", "observer", {"gain": 0.3}),
    ("deep (paper)", "deep", {"projection": "paper"}),
    ("deep (l1)", "deep", {"projection": "l1"}),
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


def study(config, seeds, noise_fraction):
    """{scenario: {variant: [tracking_rms per seed]}} and u^a_max."""
    config, _ = with_estimated_authority(config)
    base = make_skid_steer(config.model)
    half_width = (np.asarray(base.state_upper) - np.asarray(base.state_lower)) / 2
    scenarios = {
        "exact state": None,
        f"noise σ = {100 * noise_fraction:g} % of X": (
            noise_fraction * half_width
        ).tolist(),
    }
    spread = np.asarray(config.authority_estimation.initial_state_spread, float)
    table = {s: {label: [] for label, _, _ in VARIANTS} for s in scenarios}
    for seed in seeds:
        controller = replace(
            config.controller,
            learning=replace(config.controller.learning, seed=seed),
        )
        x0 = initial_state(base, controller, seed, spread)
        model = make_skid_steer(replace(config.model, initial_state=x0.tolist()))
        plan = None
        for scenario, noise in scenarios.items():
            for label, name, changes in VARIANTS:
                result = run_controller(
                    name,
                    model,
                    _variant(controller, changes),
                    config.steps,
                    reference_plan=plan,
                    measurement_noise=noise,
                    noise_seed=seed,
                )
                plan = result.reference_plan
                table[scenario][label].append(result.metrics["tracking_rms"])
    return table, config.controller.learning_authority


def format_study(table, ua_max, seeds):
    """The table as Markdown."""
    scenarios = list(table)
    lines = [
        f"u^a_max = {ua_max:.4f} (Algorithm 1), tracking_rms mean ± std over "
        f"{len(seeds)} seeds of x_0",
        "",
        "| controller | " + " | ".join(scenarios) + " |",
        "|---|" + "---:|" * len(scenarios),
    ]
    for label, _, _ in VARIANTS:
        cells = [
            f"{np.mean(table[s][label]):.4f} ± {np.std(table[s][label]):.4f}"
            for s in scenarios
        ]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(prog=__spec__.name if __spec__ else None)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--steps", type=int)
    parser.add_argument("--solver")
    parser.add_argument("--noise-fraction", type=float, default=0.01)
    args = parser.parse_args(argv)
    config = load_config()
    if args.steps:
        config = replace(config, steps=args.steps)
    if args.solver:
        mpc = replace(config.controller.mpc, solver=args.solver)
        config = replace(config, controller=replace(config.controller, mpc=mpc))
    seeds = tuple(range(args.seeds))
    table, ua_max = study(config, seeds, args.noise_fraction)
    print(format_study(table, ua_max, seeds))
    for scenario, rows in table.items():
        for label, values in rows.items():
            print(f"# {scenario} / {label}: " + " ".join(f"{v:.4f}" for v in values))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
