"""``make soak``: Deep MPC in the real-time mode for 20,000 samples, the
set-point changing every 1,000 (re-planned in a worker process) and faults
injected; memory (with the worker processes') and step-time drift. A
benchmark: it prints and writes, it asserts nothing."""

from __future__ import annotations

import argparse
from pathlib import Path

from drake_deepmpc.config import replace
from drake_deepmpc.experiments.config import load_config
from drake_deepmpc.experiments.soak import run_soak


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--samples", type=int, default=20000)
    parser.add_argument("--write", metavar="FILE", help="write the Markdown table")
    args = parser.parse_args()
    config = load_config()
    controller = replace(
        config.controller,
        learning_authority=3.0,
        mpc=replace(config.controller.mpc, solver="clarabel"),
        # In a thread, each re-plan's SNOPT solve slows the samples beside it
        # (docs/benchmarks.md), which would show in the p99 drift as noise.
        governor=replace(config.controller.governor, replan_worker="process"),
    )
    result = run_soak(config.model.make_model(), controller, args.samples)
    first_mb = result.memory_mb[0][1]
    last_mb = result.memory_mb[-1][1]
    growth = 100 * (last_mb / first_mb - 1)
    p99_first = result.window_p99(0, 1000)
    p99_last = result.window_p99(args.samples - 1000, args.samples)
    drift = 100 * (p99_last / p99_first - 1)
    rows = [
        ("samples", f"{result.samples}"),
        ("wall time [s]", f"{result.wall_time:.1f}"),
        (
            "resident memory after 1,000 / at the end [MB]",
            f"{first_mb:.1f} / {last_mb:.1f}",
        ),
        (
            "memory growth after the first 1,000 samples",
            f"{growth:+.1f} % (target <= 10 %: {'met' if growth <= 10 else 'missed'})",
        ),
        (
            "p99 step, first / last 1,000 samples [ms]",
            f"{p99_first:.3f} / {p99_last:.3f}",
        ),
        (
            "p99 drift",
            f"{drift:+.1f} % (target within 20 %: {'met' if abs(drift) <= 20 else 'missed'})",
        ),
        ("hand-over waits max [ms]", f"{result.wait_ms.max():.1f}"),
        (
            "step median / max [ms]",
            f"{float(__import__('numpy').median(result.step_ms)):.3f} / {result.step_ms.max():.1f}",
        ),
        (
            "re-plans / refused targets / re-plan overruns",
            f"{result.counts['replans']} / {result.counts['refused_targets']} / "
            f"{result.counts['replan_overruns']}",
        ),
        (
            "MPC fallbacks / state faults",
            f"{result.counts['mpc_failures']} / {result.counts['state_faults']}",
        ),
        ("max abs u / crashes", f"{result.max_abs_u:.3f} / 0"),
    ]
    lines = ["| soak figure | value |", "| --- | --- |"]
    lines += [f"| {name} | {value} |" for name, value in rows]
    table = "\n".join(lines)
    print(table)
    if args.write:
        Path(args.write).write_text(table + "\n")


if __name__ == "__main__":
    main()
