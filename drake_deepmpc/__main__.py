"""Command line: ``python -m drake_deepmpc {run,sweep,diagram,config} [CONFIG] ...``."""

from __future__ import annotations

import argparse
import contextlib
import sys
import warnings
from pathlib import Path

from drake_deepmpc import __version__
from drake_deepmpc.config import replace
from drake_deepmpc.experiments.config import (
    PACKAGED,
    dump_config,
    load_config,
)
from drake_deepmpc.experiments.robots import SkidSteerConfig
from drake_deepmpc.learning.adaptation import PROJECTIONS
from drake_deepmpc.learning.experience_selection import SELECTIONS
from drake_deepmpc.optimization.backends import SHORTHANDS, shorthand


class _Parser(argparse.ArgumentParser):
    """Bad arguments raise ValueError, which :func:`main` prints on one line."""

    def error(self, message):
        raise ValueError(message)


def argument_parser():
    """The command line's parser: ``run``, ``sweep``, ``diagram`` and
    ``config`` with their options; a bad argument raises ValueError."""
    parser = _Parser(prog="python -m drake_deepmpc")
    parser.add_argument(
        "--version", action="version", version=f"drake_deepmpc {__version__}"
    )
    commands = parser.add_subparsers(dest="command", required=True)
    run = commands.add_parser(
        "run", help="run the paper's experiment for every controller"
    )
    _add_common(run)
    run.add_argument(
        "--projection",
        choices=PROJECTIONS,
        help="the output layer's bounded set: paper (eq. 16) or l1 "
        "(||u^a||_inf <= u^a_max, reached); default: the config",
    )
    run.add_argument(
        "--selection",
        choices=SELECTIONS,
        help="the replay buffer's data-matrix column: state (z = x) or features "
        "(z = φ_j(x)); default: the config",
    )
    run.add_argument(
        "--ua-max",
        help="learning authority u^a_max: a number, or 'auto' for Algorithm 1",
    )
    run.add_argument(
        "--meshcat-html", metavar="FILE", help="save a Meshcat animation as HTML"
    )
    run.add_argument(
        "--load-network", metavar="FILE", help="start Deep MPC from a saved network"
    )
    run.add_argument(
        "--save-network", metavar="FILE", help="save Deep MPC's learned network"
    )
    run.add_argument(
        "--episodes",
        type=int,
        default=1,
        help="drive the scenario K times; Deep MPC starts each episode from the "
        "network it learned in the one before (default: 1)",
    )
    run.add_argument(
        "--realtime",
        action="store_true",
        help="pace the simulation at the wall clock, as on a robot",
    )
    run.set_defaults(handler=_run)
    grid = commands.add_parser(
        "sweep", help="tube, Deep and observer MPC over a grid of u^a_max and seeds"
    )
    _add_common(grid)
    grid.add_argument(
        "--ua-values",
        type=float,
        nargs="+",
        help=(
            "u^a_max values (default: 0 to 0.9 of half the narrowest input "
            "range, u_max for a symmetric U, with 0.6 and Algorithm 1's)"
        ),
    )
    grid.add_argument("--seeds", type=int, default=3, help="seeds per u^a_max value")
    grid.add_argument(
        "--projections",
        choices=PROJECTIONS,
        nargs="+",
        help="output-layer projections to compare (default: the config's)",
    )
    grid.add_argument(
        "--disturbance-scales",
        type=float,
        nargs="+",
        default=[1.0],
        help="factors on the true uncertainty h (default: 1)",
    )
    grid.add_argument(
        "--jobs", type=int, default=2, help="worker processes (1: serial)"
    )
    grid.add_argument("--scheduler", metavar="ADDRESS", help="a Dask scheduler")
    grid.set_defaults(handler=_sweep)
    diagram = commands.add_parser(
        "diagram", help="render the controller and closed-loop diagrams (Graphviz)"
    )
    diagram.add_argument("config", nargs="?", help="YAML config (default: the paper's)")
    diagram.add_argument("--out", default="docs/images", help="output folder")
    diagram.set_defaults(handler=_render_diagrams)
    show = commands.add_parser(
        "config", help="print the config with every field spelled out (YAML)"
    )
    show.add_argument("config", nargs="?", help="YAML config (default: the paper's)")
    show.set_defaults(handler=_show_config)
    return parser


def _add_common(command):
    command.add_argument(
        "config",
        nargs="?",
        help=f"YAML config, or a packaged one: {PACKAGED[0]} (the default), "
        + ", ".join(PACKAGED[1:]),
    )
    command.add_argument(
        "--solver",
        choices=SHORTHANDS,
        help="the tracking MPC's backend, a shorthand for mpc.solver: sqp (the "
        "exact-Hessian SQP, condensed QPs by DAQP), daqp (the real-time QP, "
        "condensed, DAQP), clarabel or osqp (the real-time QP whole), snopt or "
        "ipopt (the NLP); default: the config's",
    )
    command.add_argument("--steps", type=int, help="number of control steps T")
    command.add_argument("--out", default="results", help="output folder")
    command.add_argument("--quiet", action="store_true", help="no progress bar")


def configure(args):
    """The config file with the command line's overrides, validated, every
    section against the robot's model before anything runs or prints.

    Args:
        args: The parsed command line of ``run`` or ``sweep``
            (:func:`argument_parser`).

    Returns:
        (config, model).
    """
    config = load_config(args.config)
    controller = config.controller
    ua_max = getattr(args, "ua_max", None)
    if ua_max not in (None, "auto"):
        try:
            ua_max = float(ua_max)
        except ValueError:
            raise ValueError(
                f"--ua-max={ua_max!r} is invalid; allowed: a number or 'auto'"
            ) from None
        controller = replace(controller, learning_authority=ua_max)
    if args.solver is not None:
        controller = replace(
            controller, mpc=replace(controller.mpc, solver=args.solver)
        )
    for name in ("projection", "selection"):
        if getattr(args, name, None) is not None:
            learning = replace(controller.learning, **{name: getattr(args, name)})
            controller = replace(controller, learning=learning)
    config = replace(config, controller=controller)
    if args.steps is not None:
        config = replace(config, steps=args.steps)
    config.validate()
    model = config.model.make_model()
    config.controller.validate(model)
    return config, model


def _render_diagrams(args):
    from drake_deepmpc.closed_loop import build_closed_loop, is_continuous
    from drake_deepmpc.controllers import build_deep_mpc_controller
    from drake_deepmpc.diagram_pictures import render_diagram

    config = load_config(args.config)
    model = config.model.make_model()
    plant = config.model.make_plant(model)
    controller = build_deep_mpc_controller(
        model,
        config.controller,
        name="deep_mpc_controller",
        continuous_plant=is_continuous(plant),
    )
    loop = build_closed_loop(model, controller, plant=plant)
    for name, diagram in [
        ("deep_mpc_controller", controller),
        ("closed_loop", loop.diagram),
    ]:
        path = render_diagram(diagram, f"{args.out}/{name}.svg", max_depth=1)
        if path is not None:
            render_diagram(diagram, f"{args.out}/{name}.png", max_depth=1)
            print(f"wrote {path} and .png")
    return 0


def _show_config(args):
    print(dump_config(load_config(args.config)), end="")
    return 0


def _sweep(args):
    from drake_deepmpc.experiments import sweep as grid

    config, _ = configure(args)
    if not isinstance(config.model, SkidSteerConfig):
        raise ValueError(
            "sweep: the config's model is a Drake robot; the sweep's "
            "disturbance scales are the skid-steer's (use `run` for a scenario)"
        )
    if args.seeds < 1 or args.jobs < 1:
        raise ValueError(
            f"--seeds={args.seeds} / --jobs={args.jobs} is invalid; allowed: >= 1"
        )
    axes = {
        "projections": tuple(
            args.projections or [config.controller.learning.projection]
        ),
        "disturbance_scales": tuple(args.disturbance_scales),
    }
    if min(axes["disturbance_scales"]) < 0:
        raise ValueError(
            f"--disturbance-scales={list(args.disturbance_scales)} is invalid; "
            "allowed: numbers >= 0"
        )
    with contextlib.ExitStack() as stack:
        executor = None
        if args.scheduler:
            from distributed import Client

            executor = stack.enter_context(Client(args.scheduler)).get_executor()
        elif args.jobs > 1:
            executor = stack.enter_context(grid.default_executor(args.jobs))
        seeds = tuple(range(args.seeds))
        result = grid.sweep(
            config, args.ua_values, seeds, executor, not args.quiet, **axes
        )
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


def _run(args):
    from drake_deepmpc.experiments.authority_report import authority_report
    from drake_deepmpc.experiments.paper import (
        episode_results,
        format_table,
        run_episodes,
        with_algorithm1_report,
        write_results,
    )
    from drake_deepmpc.experiments.solver_report import solver_warning

    config, model = configure(args)
    # The fields left None, chosen for the model: what the run prints uses.
    config = replace(config, controller=config.controller.resolved(model))
    if args.ua_max == "auto":
        config, algorithm1 = with_algorithm1_report(config, model)
        print(
            f"Algorithm 1: w_max = {algorithm1.w_max:.4f}, u^a_max = "
            f"{config.controller.learning_authority:.4f} (margin "
            f"{config.authority_estimation.margin:g}), used for Deep MPC; "
            f"{algorithm1.share_text()}"
        )
    else:
        print(f"u^a_max = {config.controller.learning_authority:g}")
    runs = run_episodes(
        config,
        args.episodes,
        progress=not args.quiet,
        load_network_from=args.load_network,
        save_network_to=args.save_network,
        realtime=args.realtime,
        model=model,
    )
    results = episode_results(runs)
    write_results(
        model,
        results,
        Path(args.out),
        config.controller.learning_authority,
        figures_of=runs[-1],
    )
    print(format_table(results))
    solver = shorthand(config.controller.mpc.backend())
    for name, result in results.items():
        warning = solver_warning(name, solver, result.log, config.mpc_failure_warning)
        if warning is not None:
            print(f"warning: {warning}")
    if "deep" in runs[-1]:
        deep = runs[-1]["deep"]
        report = authority_report(
            model, deep.log, config.controller.learning_authority, deep.projection
        )
        print(report.text())
    print(f"wrote {args.out}/metrics.json, logs and figures")
    if args.meshcat_html:
        from drake_deepmpc.visualization import save_meshcat_html

        # A URDF/SDF robot is drawn from its file, the others as the lane.
        robot_file = getattr(config.model, "file", None)
        path = save_meshcat_html(
            model, runs[-1], args.meshcat_html, robot_file=robot_file
        )
        print(f"wrote the Meshcat animation {path}")
    return 0


def _format_warning(message, category, filename, lineno, line=None):
    return f"warning: {message}\n"


def main(argv=None):
    """Runs the command line; returns the exit status (2 for a bad input).
    Warnings (a run's deadline misses, refused targets …) print as
    ``warning: …`` lines."""
    warnings.formatwarning = _format_warning
    try:
        args = argument_parser().parse_args(argv)
        return args.handler(args)
    except (ValueError, RuntimeError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
