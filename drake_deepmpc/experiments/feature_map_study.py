"""Your own network where it matters: Deep MPC with the built-in MLP and with
Fourier features (:mod:`drake_deepmpc.learning.networks`) on the fast-varying
disturbance h + 1.5·sin(12 x)·[1, −1], against the disturbance observer, over
repeated episodes and seeds of x_0 (docs/own_network.md).

``python -m drake_deepmpc.experiments.feature_map_study [--seeds S]
[--episodes K] [--jobs J]`` prints tracking_rms per episode (mean ± std over
the seeds), the longest training round and the rounds over their window,
and its wall time.
"""

import argparse
import contextlib
import time

import numpy as np

from drake_deepmpc.config import replace
from drake_deepmpc.experiments.config import load_config
from drake_deepmpc.experiments.fair_study import FAST
from drake_deepmpc.experiments.paper import episode_metrics, with_algorithm1_report
from drake_deepmpc.experiments.sweep import default_executor, seeded_start

FOURIER = "drake_deepmpc.learning.networks:skid_steer_fourier_features"
#: The learning options every Deep MPC row shares: the ℓ1 projection (u^a
#: gets its whole authority), the measured disturbance as labels
#: (docs/learning.md), and rounds handed over 10 samples (0.5 s) after they
#: start, a window a torch network's round fits (`make bench` section 11
#: times the rounds of both).
LEARNING = {"projection": "l1", "labels": "disturbance", "transfer_delay": 10}
#: (row label, controller, changes to the learning config): each network
#: with the paper's training target (the hidden layers, K frozen) and with
#: K trained too (``training_target: joint``).
ROWS = (
    ("observer γ=1", "observer", {}),
    ("Deep MPC, built-in MLP", "deep", {}),
    ("Deep MPC, built-in MLP, joint", "deep", {"training_target": "joint"}),
    ("Deep MPC, Fourier features", "deep", {"network": FOURIER}),
    (
        "Deep MPC, Fourier features, joint",
        "deep",
        {"network": FOURIER, "training_target": "joint"},
    ),
)


def study_config(steps=None):
    """The paper's experiment on the fast h at Algorithm 1's u^a_max.

    Args:
        steps: Samples per episode, or None for the paper's.
    """
    config = load_config()
    controller = replace(
        config.controller,
        mpc=replace(config.controller.mpc, solver="daqp"),
        learning=replace(config.controller.learning, **LEARNING),
    )
    config = replace(
        config,
        steps=steps or config.steps,
        model=replace(config.model, **FAST),
        controller=controller,
    )
    return with_algorithm1_report(config)[0]


def run_row(config, name, changes, seed, episodes):
    """(tracking_rms per episode, the longest training round [ms], rounds
    over their window) of one row on seed ``seed``'s x_0 (a pure function:
    the executor's task).

    Args:
        config: The experiment config of :func:`study_config`.
        name: The controller's name (a key of ``CONTROLLERS``).
        changes: The row's changes to the learning config.
        seed: Seeds x_0 and the learning.
        episodes: The number of episodes.
    """
    controller = replace(
        config.controller,
        learning=replace(config.controller.learning, seed=seed, **changes),
    )
    metrics = episode_metrics(seeded_start(config, controller, seed), name, episodes)
    return (
        [m["tracking_rms"] for m in metrics],
        max(m.get("training_round_ms_max", 0.0) for m in metrics),
        sum(m.get("training_overruns", 0) for m in metrics),
    )


def study(config, seeds, episodes, executor=None):
    """{row label: ((seeds, episodes) array of tracking_rms, the longest
    training round [ms], rounds over their window)}.

    Args:
        config: The experiment config of :func:`study_config`.
        seeds: The seeds of x_0, one run of each row per seed.
        episodes: The number of episodes of each run.
        executor: A ``concurrent.futures`` executor, or None to run serially.
    """
    calls = [(config, *row[1:], seed, episodes) for row in ROWS for seed in seeds]
    # Row-major: each row's runs, one per seed, in turn.
    results = list((executor.map if executor else map)(run_row, *zip(*calls)))
    table = {}
    for i, (label, _, _) in enumerate(ROWS):
        rows = results[i * len(seeds) : (i + 1) * len(seeds)]
        runs = np.array([r[0] for r in rows])
        table[label] = (runs, max(r[1] for r in rows), sum(r[2] for r in rows))
    return table


def format_table(table, shown, ua_max, seeds):
    """Markdown: episodes ``shown`` (1-based) as columns, and the ratio of
    each row's last shown episode to the observer's.

    Args:
        table: What :func:`study` returns.
        shown: The episodes shown, 1-based, ascending.
        ua_max: u^a_max, for the caption.
        seeds: The seeds of the runs, for the caption.
    """
    lines = [
        f"tracking_rms, mean ± std over {len(seeds)} seeds of x_0, u^a_max = "
        f"{ua_max:.2f} (Algorithm 1 on the fast h)",
        "",
        "| controller | "
        + " | ".join(f"episode {k}" for k in shown)
        + f" | episode {shown[-1]} / observer | round max [ms] | overruns |",
        "|---|" + "---:|" * (len(shown) + 3),
    ]
    observer = np.mean(table[ROWS[0][0]][0][:, shown[-1] - 1])
    for label, (values, round_max, overruns) in table.items():
        cells = [f"{values[:, k - 1].mean():.4f} ± {values[:, k - 1].std():.4f}"
                 for k in shown]  # fmt: skip
        ratio = values[:, shown[-1] - 1].mean() / observer
        cells += [f"{ratio:.2f}", f"{round_max:.0f}", f"{overruns}"]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None):
    """The study's command line (``python -m
    drake_deepmpc.experiments.feature_map_study --help``); returns the exit
    status.

    Args:
        argv: The arguments, or None for ``sys.argv[1:]``.
    """
    parser = argparse.ArgumentParser(prog=__spec__.name if __spec__ else None)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--steps", type=int)
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args(argv)
    start = time.perf_counter()
    config = study_config(args.steps)
    seeds = tuple(range(args.seeds))
    pool = default_executor(args.jobs) if args.jobs > 1 else contextlib.nullcontext()
    with pool as executor:
        table = study(config, seeds, args.episodes, executor)
    shown = sorted({1, min(3, args.episodes), args.episodes})
    print(format_table(table, shown, config.controller.learning_authority, seeds))
    for label, (values, _, _) in table.items():
        for seed, row in zip(seeds, values):
            print(f"# {label}, seed {seed}: " + " ".join(f"{v:.4f}" for v in row))
    print(f"wall time {time.perf_counter() - start:.0f} s on {args.jobs} workers")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
