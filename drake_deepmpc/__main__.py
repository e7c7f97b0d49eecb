"""Command line: ``python -m drake_deepmpc run [CONFIG] [options]``."""

from __future__ import annotations

import argparse
import sys

from drake_deepmpc.config import load_config, replace


def _parser():
    parser = argparse.ArgumentParser(prog="python -m drake_deepmpc")
    commands = parser.add_subparsers(dest="command", required=True)
    run = commands.add_parser(
        "run", help="run the paper's experiment for every controller"
    )
    run.add_argument("config", nargs="?", help="YAML config (default: the paper's)")
    run.add_argument(
        "--ua-max",
        help="learning authority u^a_max: a number, or 'auto' for Algorithm 1",
    )
    run.add_argument(
        "--solver",
        help="tracking-MPC solver: snopt or ipopt (exact NLP), osqp or clarabel "
        "(real-time QP)",
    )
    run.add_argument("--steps", type=int, help="number of control steps T")
    run.add_argument("--out", default="results", help="output folder")
    run.add_argument(
        "--meshcat-html", metavar="FILE", help="save a Meshcat animation as HTML"
    )
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.add_argument(
        "--load-network", metavar="FILE", help="start Deep MPC from a saved network"
    )
    run.add_argument(
        "--save-network", metavar="FILE", help="save Deep MPC's learned network"
    )
    grid = commands.add_parser(
        "sweep", help="tube vs Deep MPC over a grid of u^a_max and seeds"
    )
    grid.add_argument("config", nargs="?", help="YAML config (default: the paper's)")
    grid.add_argument(
        "--ua-values",
        type=float,
        nargs="+",
        help="u^a_max values (default: 0 to 0.9 u_max with 0.6 and Algorithm 1's)",
    )
    grid.add_argument("--seeds", type=int, default=3, help="seeds per u^a_max value")
    grid.add_argument("--steps", type=int, help="number of control steps T")
    grid.add_argument(
        "--solver",
        default="clarabel",
        help="tracking-MPC solver (default: the real-time clarabel mode)",
    )
    grid.add_argument(
        "--jobs", type=int, default=2, help="worker processes (1: serial)"
    )
    grid.add_argument("--scheduler", metavar="ADDRESS", help="a Dask scheduler")
    grid.add_argument("--out", default="results", help="output folder")
    grid.add_argument("--quiet", action="store_true", help="no progress bar")
    diagram = commands.add_parser(
        "diagram", help="render the controller and closed-loop diagrams (Graphviz)"
    )
    diagram.add_argument("config", nargs="?", help="YAML config (default: the paper's)")
    diagram.add_argument("--out", default="docs/images", help="output folder")
    return parser


def _render_diagrams(args):
    from drake_deepmpc.closed_loop import build_closed_loop
    from drake_deepmpc.config import make_skid_steer
    from drake_deepmpc.controllers import build_deep_mpc_controller
    from drake_deepmpc.visualization import render_diagram

    config = load_config(args.config)
    model = make_skid_steer(config.model)
    controller = build_deep_mpc_controller(model, config.controller)
    loop = build_closed_loop(model, controller)
    for name, diagram, depth in [
        ("deep_mpc_controller", controller, 1),
        ("closed_loop", loop.diagram, 1),
    ]:
        path = render_diagram(diagram, f"{args.out}/{name}.svg", max_depth=depth)
        if path is not None:
            render_diagram(diagram, f"{args.out}/{name}.png", max_depth=depth)
            print(f"wrote {path} and .png")
    return 0


def _configure(args):
    config = load_config(args.config)
    controller = config.controller
    if args.ua_max not in (None, "auto"):
        try:
            ua_max = float(args.ua_max)
        except ValueError:
            raise ValueError(
                f"--ua-max={args.ua_max!r} is invalid; allowed: a number or 'auto'"
            ) from None
        controller = replace(controller, learning_authority=ua_max)
    if args.solver is not None:
        controller = replace(
            controller, mpc=replace(controller.mpc, solver=args.solver)
        )
    config = replace(config, controller=controller)
    if args.steps is not None:
        config = replace(config, steps=args.steps)
    return config


def _run_sweep(args):
    from pathlib import Path

    from drake_deepmpc.experiments import sweep as grid

    config = load_config(args.config)
    controller = config.controller
    controller = replace(controller, mpc=replace(controller.mpc, solver=args.solver))
    config = replace(config, controller=controller)
    if args.steps is not None:
        config = replace(config, steps=args.steps)
    if args.seeds < 1 or args.jobs < 1:
        raise ValueError(
            f"--seeds={args.seeds} / --jobs={args.jobs} is invalid; allowed: >= 1"
        )
    seeds = tuple(range(args.seeds))
    if args.scheduler:
        from distributed import Client

        with Client(args.scheduler) as client:
            result = grid.sweep(
                config, args.ua_values, seeds, client.get_executor(), not args.quiet
            )
    elif args.jobs > 1:
        with grid.default_executor(args.jobs) as executor:
            result = grid.sweep(config, args.ua_values, seeds, executor, not args.quiet)
    else:
        result = grid.sweep(config, args.ua_values, seeds, None, not args.quiet)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    grid.write_csv(result, out / "sweep.csv")
    grid.plot_sweep(result, config.steps).savefig(out / "sweep.png", dpi=120)
    print(grid.format_summary(result, config.steps))
    print(
        f"{len(result.rows)} runs in {result.wall_time:.1f} s; wrote "
        f"{out}/sweep.csv and {out}/sweep.png"
    )
    return 0


def main(argv=None):
    """Runs the command line; returns the exit status (2 for a bad input)."""
    args = _parser().parse_args(argv)
    if args.command == "sweep":
        try:
            return _run_sweep(args)
        except (ValueError, RuntimeError, OSError) as error:
            print(f"error: {error}", file=sys.stderr)
            return 2
    if args.command == "diagram":
        try:
            return _render_diagrams(args)
        except (ValueError, RuntimeError) as error:
            print(f"error: {error}", file=sys.stderr)
            return 2
    from drake_deepmpc.experiments.paper import (
        format_table,
        run_experiment,
        with_estimated_authority,
    )

    try:
        config = _configure(args)
        if args.ua_max == "auto":
            config, w_max = with_estimated_authority(config)
            print(
                f"Algorithm 1: w_max = {w_max:.4f}, u^a_max = "
                f"{config.controller.learning_authority:.4f} (margin "
                f"{config.authority_estimation.margin:g}), used for Deep MPC"
            )
        else:
            print(f"u^a_max = {config.controller.learning_authority:g}")
        results = run_experiment(
            config,
            out_dir=args.out,
            progress=not args.quiet,
            load_network_from=args.load_network,
            save_network_to=args.save_network,
        )
    except (ValueError, RuntimeError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(format_table(results))
    if "deep" in results:
        from drake_deepmpc.config import make_skid_steer
        from drake_deepmpc.experiments.diagnostics import authority_report

        deep = results["deep"]
        print(
            authority_report(
                make_skid_steer(config.model),
                deep.log,
                config.controller.learning_authority,
                deep.metrics["mpc_failures"],
            ).text()
        )
    print(f"wrote {args.out}/metrics.json, logs and figures")
    if args.meshcat_html:
        from drake_deepmpc.config import make_skid_steer
        from drake_deepmpc.visualization import save_meshcat_html

        path = save_meshcat_html(
            make_skid_steer(config.model), results, args.meshcat_html
        )
        print(f"wrote the Meshcat animation {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
