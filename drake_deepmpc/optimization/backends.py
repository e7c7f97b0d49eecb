"""The solver backends, chosen by name in the config, as acados' options are.

A backend is a tagged union in YAML (``mpc.solver: !Sqp {qp: daqp}``) or a
shorthand string (``mpc.solver: clarabel``, the CLI's ``--solver``):

==========  ==========================================================
shorthand   backend
==========  ==========================================================
sqp         ``!Sqp {qp: daqp}``: SQP with the exact Hessian of the
            Lagrangian, each QP condensed and solved by DAQP
daqp        ``!Qp {solver: daqp}``: the real-time iteration, one QP on
            the dynamics linearized about the warm start, condensed, DAQP
clarabel    ``!Qp {solver: clarabel}``: that QP whole, by Drake's Clarabel
osqp        ``!Qp {solver: osqp}``: that QP whole, by Drake's OSQP
snopt       ``!Snopt {}``: the NLP with the exact dynamics, Drake's SNOPT
ipopt       ``!Ipopt {}``: the NLP, Drake's IPOPT
==========  ==========================================================

A condensed QP (``daqp``) eliminates the states by the linearized dynamics:
it solves the package's own program only while x_0 is pinned and no later
state is bounded, which the tracking MPC's program is, and no user addition
(checked when the MPC initializes, with an error naming a backend that
solves the program whole). Where a condensed QP cannot be solved (DAQP
reports no solution, or the exact SQP's reduced Hessian is not positive
definite), that one QP is solved whole by Clarabel.

``options`` pass through to Drake's `SolverOptions` untouched, keyed by the
solver's own option names (DAQP's to `daqp.solve` as its settings; the whole
QPs Clarabel solves under DAQP take Clarabel's defaults). A YAML number
without a dot or exponent sign (``1e-3``) reads as a string; such strings are
passed as numbers.
"""

import inspect
from dataclasses import dataclass, field

import daqp
from pydrake.solvers import (
    ClarabelSolver,
    IpoptSolver,
    OsqpSolver,
    SnoptSolver,
    SolverOptions,
)

from drake_deepmpc.validation import require, require_one_of

#: The QP solvers: DAQP on the condensed QP, Drake's on the whole one.
QP_SOLVERS = ("daqp", "clarabel", "osqp")
#: The QP solvers of a program with bounded states (the governor's).
WHOLE_QP_SOLVERS = ("clarabel", "osqp")
#: The settings ``options`` may give DAQP: the keyword arguments of
#: `daqp.solve` after its problem data and warm starts.
DAQP_SETTINGS = tuple(
    name
    for name in list(inspect.signature(daqp.solve).parameters)[8:]
    if name not in ("primal_start", "dual_start")
)

Options = dict[str, float | int | str]


@dataclass
class Sqp:
    """Sequential quadratic programming with the exact Hessian of the
    Lagrangian (quadratic convergence): at most ``iterations`` QPs, stopping
    once a step changes no variable by more than ``tolerance``."""

    qp: str = "daqp"  # one of QP_SOLVERS
    iterations: int = 20
    # It converges quadratically, so the last iterate is far closer (here
    # about step² / 100) to the solution than the tolerance.
    tolerance: float = 1e-6
    qp_options: Options = field(default_factory=dict)  # the QP solver's


@dataclass
class Qp:
    """The real-time iteration: QPs on the dynamics linearized about the
    warm start (the cost's exact Hessian, the constraints' exact Jacobians,
    no curvature of the dynamics), re-linearized about each solution; at
    most ``iterations`` QPs, stopping once a step is below ``tolerance``
    (0: always ``iterations``)."""

    solver: str = "daqp"  # one of QP_SOLVERS
    iterations: int = 1
    tolerance: float = 0.0
    options: Options = field(default_factory=dict)


@dataclass
class Snopt:
    """The NLP with the exact dynamics, by Drake's SNOPT."""

    options: Options = field(
        default_factory=lambda: {
            "Major iterations limit": 500,
            "Major feasibility tolerance": 1e-9,
        }
    )


@dataclass
class Ipopt:
    """The NLP with the exact dynamics, by Drake's IPOPT.

    Drake gives IPOPT no Hessian, so it runs limited-memory BFGS; its memory
    (``limited_memory_max_history``, when not given) is set to the program's
    free inputs N·m, at least 30: the default 6 pairs cannot represent the
    curvature of 20 inputs under Q_f = 1e5·I (it stalls near a dual
    infeasibility of 1e-3). SPRAL (Drake's only linear solver) unscaled and
    tol 1e-7 solve the paper's samples within 1e-5 of a tol-1e-10 solve.
    """

    options: Options = field(
        default_factory=lambda: {
            "print_level": 0,
            "max_iter": 500,
            "spral_scaling": "none",
            "spral_nemin": 8,
            "tol": 1e-7,
        }
    )


#: What ``mpc.solver`` holds: a backend, or its shorthand (see the table).
SolverChoice = str | Sqp | Qp | Snopt | Ipopt

SHORTHANDS = ("sqp", "daqp", "clarabel", "osqp", "snopt", "ipopt")


def _validate_qp(backend, prefix):
    """ValueError naming the field of an :class:`Sqp` or :class:`Qp` (at
    ``prefix``) that is out of its allowed range. (The NLPs' options are the
    solver's own, which it checks when it solves.)"""
    solver, options = qp_solver(backend)
    name, options_name = (
        ("qp", "qp_options") if isinstance(backend, Sqp) else ("solver", "options")
    )
    require_one_of(f"{prefix}.{name}", solver, QP_SOLVERS)
    if solver == "daqp":
        # DAQP takes its settings as keyword arguments: an unknown one would
        # raise a TypeError in the first sample, not a failed solve.
        for key in options:
            require(
                key in DAQP_SETTINGS,
                f"{prefix}.{options_name}",
                key,
                f"DAQP's settings {DAQP_SETTINGS}",
            )
    iterations, tolerance = backend.iterations, backend.tolerance
    require(iterations >= 1, f"{prefix}.iterations", iterations, "an integer >= 1")
    require(tolerance >= 0, f"{prefix}.tolerance", tolerance, "[0, inf)")


def resolve(choice, prefix="mpc.solver"):
    """The backend a ``solver`` field names (a shorthand string or a backend),
    validated; ValueError naming ``prefix`` otherwise.

    Args:
        choice: One of :data:`SHORTHANDS`, or an :class:`Sqp`, :class:`Qp`,
            :class:`Snopt` or :class:`Ipopt`.
        prefix: The field's path, for the error.

    Raises:
        ValueError: naming ``prefix`` (or one of its fields) when ``choice`` is
            neither, or is out of its allowed range.
    """
    if isinstance(choice, str):
        require_one_of(prefix, choice, SHORTHANDS)
        backend = {"sqp": Sqp, "snopt": Snopt, "ipopt": Ipopt}.get(choice)
        choice = backend() if backend else Qp(choice)
    require(
        isinstance(choice, (Sqp, Qp, Snopt, Ipopt)),
        prefix,
        choice,
        f"one of {SHORTHANDS} or !Sqp, !Qp, !Snopt, !Ipopt",
    )
    if isinstance(choice, (Sqp, Qp)):
        _validate_qp(choice, prefix)
    return choice


def shorthand(backend) -> str:
    """The shorthand nearest ``backend`` (its solver's name), for reports.

    Args:
        backend: An :class:`Sqp`, :class:`Qp`, :class:`Snopt` or :class:`Ipopt`.
    """
    if isinstance(backend, Sqp):
        return "sqp"
    if isinstance(backend, Qp):
        return backend.solver
    return type(backend).__name__.lower()


def qp_solver(backend):
    """(name, options) of the QP solver of an :class:`Sqp` or :class:`Qp`.

    Args:
        backend: An :class:`Sqp` or a :class:`Qp`.
    """
    if isinstance(backend, Sqp):
        return backend.qp, backend.qp_options
    return backend.solver, backend.options


_DRAKE_SOLVERS = {
    "clarabel": ClarabelSolver,
    "osqp": OsqpSolver,
    "snopt": SnoptSolver,
    "ipopt": IpoptSolver,
}

#: Each Drake QP solver's defaults here. OSQP's own 1e-3 tolerances are
#: visibly inexact under Q_f = 1e5·I; polishing makes its active set exact.
QP_DEFAULTS = {
    "clarabel": {"max_iter": 10000},
    "osqp": {"eps_abs": 1e-8, "eps_rel": 1e-8, "max_iter": 10000, "polishing": 1},
}


def make_solver(name, options):
    """A Drake solver by name and its `SolverOptions` holding ``options``.

    Args:
        name: A Drake solver's name, e.g. "daqp", "clarabel", "snopt".
        options: The solver's options by name (numeric strings become numbers).

    Raises:
        ValueError: if the solver is not in this Drake build.
    """
    solver = _DRAKE_SOLVERS[name]()
    if not solver.available():
        raise ValueError(f"solver={name!r} is not available in this Drake build")
    solver_options = SolverOptions()
    for key, value in option_values(options).items():
        solver_options.SetOption(solver.id(), key, value)
    return solver, solver_options


def qp_options(name, options):
    """A Drake QP solver's defaults (:data:`QP_DEFAULTS`) with ``options``.

    Args:
        name: The QP solver's name.
        options: The options the configuration gives, which win.
    """
    return {**QP_DEFAULTS.get(name, {}), **options}


def nlp_options(backend, degrees_of_freedom):
    """The options of an NLP backend for a program of ``degrees_of_freedom``
    free inputs (see :class:`Ipopt` on its quasi-Newton memory).

    Args:
        backend: A :class:`Snopt` or an :class:`Ipopt`.
        degrees_of_freedom: The program's number of free inputs, N·m.
    """
    if isinstance(backend, Ipopt):
        memory = max(30, int(degrees_of_freedom))
        return {"limited_memory_max_history": memory, **backend.options}
    return dict(backend.options)


def option_values(options):
    """``options`` with each numeric string (YAML's ``1e-3``) a number.

    Args:
        options: Solver options by name.
    """
    return {key: _option_value(value) for key, value in options.items()}


def _option_value(value):
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return value
    return value
