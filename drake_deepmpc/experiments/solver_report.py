"""What the tracking MPC's solver did in a run: its statuses and a warning
when it fell back in more than a few percent of the samples (a run's
deadline misses are warned about by
:func:`~drake_deepmpc.closed_loop.simulate`)."""

from __future__ import annotations

from drake_deepmpc.metrics import status_counts

#: Statuses that mean eq. (13) had no solution within the constraints, which
#: a learning authority that leaves Ū too small can cause; any other failure
#: is the solver's.
INFEASIBLE_STATUSES = ("InfeasibleConstraints", "InfeasibleOrUnbounded")


def infeasible_failures(log) -> int:
    """Failed samples whose status says eq. (13) was infeasible.

    Args:
        log: A run's :class:`~drake_deepmpc.closed_loop.SimulationLog`.
    """
    return sum(
        status_counts(log, failed_only=True).get(name, 0)
        for name in INFEASIBLE_STATUSES
    )


def solver_warning(controller, solver, log, threshold):
    """A warning when the MPC fell back, or its SQP did not converge, in more
    than ``threshold`` (a share) of the samples of ``controller``'s run, or
    None.

    It names the solver, the samples and their statuses and says what to try.

    Args:
        controller: The controller's name, for the message.
        solver: The MPC's solver shorthand.
        log: The run's :class:`~drake_deepmpc.closed_loop.SimulationLog`.
        threshold: The share of samples above which it warns.
    """
    samples = log["mpc_diagnostics"].shape[0]
    failures = status_counts(log, failed_only=True)
    count = sum(failures.values())
    not_converged = status_counts(log).get("NotConverged", 0)
    if samples == 0 or count + not_converged <= threshold * samples:
        return None
    lines = []
    if count > threshold * samples:
        statuses = ", ".join(f"{name} ×{n}" for name, n in failures.items())
        advice = (
            "try --solver snopt (the exact NLP) or daqp (the real-time QP)"
            if solver not in ("snopt", "daqp")
            else "raise the backend's iteration limit, or try another --solver"
        )
        lines.append(
            f"the tracking MPC's solver {solver} failed in {count} of {samples} "
            f"samples of {controller} ({100 * count / samples:.0f} %: "
            f"{statuses}); those samples fell back to the previous plan. To fix "
            f"it, {advice}."
        )
    if not_converged > threshold * samples:
        lines.append(
            f"the tracking MPC's SQP ({solver}) did not converge in "
            f"{not_converged} of {samples} samples of {controller} "
            f"({100 * not_converged / samples:.0f} %, status NotConverged); "
            "those samples applied the last iterate. To fix it, raise "
            "mpc.solver's iterations or its tolerance."
        )
    return "\n".join(lines) or None
