"""``python benchmarks/noise_grids.py``: how far learning gets at 3 % and 5 %
sensor noise, on development seeds (never the fair study's tuning or
held-out ones). A benchmark of the study's design: it prints each
candidate's mean tracking_rms (the last of 3 episodes, as the study's noise
columns), each family's best and the learner's best over the observer's; it
asserts nothing.

- With the EKF (the default): the observer's grid of the study, γ ∈ {0.1,
  0.2, 0.5} × the filter's q ∈ {0.01, 0.03}, against Deep MPC over a wider
  one, θ ∈ {0.03, 0.1, 0.3} × q × ``learning.labels`` ∈ {output (the
  study's), disturbance}, the study's structure otherwise.
- ``--raw`` (no estimator): the observer's and the hybrid's 6 candidates of
  the study each.

    python benchmarks/noise_grids.py --jobs 2 [--raw]
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from drake_deepmpc.config import replace
from drake_deepmpc.experiments import fair_study as study
from drake_deepmpc.experiments.paper import with_algorithm1_report

SEEDS = tuple(range(200, 210))
GAINS = (0.1, 0.2, 0.5)
RATES = (0.03, 0.1, 0.3)
LABELS = ("output", "disturbance")


def raw_candidates():
    """The study's own candidates of the observer and the hybrid."""
    for family in ("observer", "hybrid"):
        episodes = 1 if family == "observer" else 3
        for learning, gain, q in study.candidates(family, False):
            rate = dict(learning).get("adaptation_rate")
            name = f"γ = {gain}" if rate is None else f"θ = {rate}, γ = {gain}"
            yield family, name, (learning, gain, episodes, q)


def candidates():
    """(family, name, the Task's learning, γ, episodes and q) of each."""
    for q in study.PROCESS_FRACTIONS:
        for gain in GAINS:
            yield "observer", f"γ = {gain}, q = {q}", ((), gain, 1, q)
        for labels in LABELS:
            for rate in RATES:
                learning = dict(study.DEEP_STRUCTURE, adaptation_rate=rate)
                learning["labels"] = labels
                option = (tuple(sorted(learning.items())), 1.0, 3, q)
                yield "deep", f"{labels} labels, θ = {rate}, q = {q}", option


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--raw", action="store_true", help="no estimator")
    args = parser.parse_args()
    labels = ("noise 3 %", "noise 5 %")
    if not args.raw:
        labels = tuple(f"{label} + EKF" for label in labels)
    learner, options = ("hybrid", raw_candidates) if args.raw else ("deep", candidates)
    config = study.study_config()
    scenarios = [s for s in study.SCENARIOS if s.label in labels]
    jobs = []
    for scenario in scenarios:
        # At Algorithm 1's u^a_max on the scenario's plant, as the study.
        model = replace(config.model, **scenario.model)
        scenario_config = with_algorithm1_report(replace(config, model=model))[0]
        for family, name, (learning, gain, episodes, q) in options():
            for seed in SEEDS:
                task = study.Task(scenario, family, seed, learning, gain, episodes, q)
                jobs.append(((scenario.label, family, name), scenario_config, task))
    with ProcessPoolExecutor(args.jobs) as executor:
        futures = [executor.submit(study.run_task, c, t) for _, c, t in jobs]
        results = [future.result()[-1] for future in futures]
    scores = {}
    for (key, _, _), result in zip(jobs, results):
        scores.setdefault(key, []).append(result)
    for label in labels:
        print(f"## {label} (seeds {SEEDS[0]}–{SEEDS[-1]}, mean tracking_rms)")
        best = {}
        for (scenario, family, name), values in scores.items():
            if scenario != label:
                continue
            mean = float(np.mean(values))
            print(f"{family} {name}: {mean:.4f}")
            if mean < best.get(family, (np.inf,))[0]:
                best[family] = (mean, name)
        ratio = best[learner][0] / best["observer"][0]
        print(
            f"best: observer {best['observer'][0]:.4f} ({best['observer'][1]}), "
            f"{learner} {best[learner][0]:.4f} ({best[learner][1]}); {learner} / "
            f"observer {ratio:.2f}"
        )


if __name__ == "__main__":
    main()
