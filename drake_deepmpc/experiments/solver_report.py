"""What the tracking MPC's solver did in a run: its statuses, a warning when
it fell back in more than a few percent of the samples, and one when samples
missed their deadline."""

from __future__ import annotations

import numpy as np

from drake_deepmpc.metrics import failure_counts, status_counts

#: Statuses that mean eq. (13) had no solution within the constraints, which
#: a learning authority that leaves Ū too small can cause; any other failure
#: is the solver's.
INFEASIBLE_STATUSES = ("InfeasibleConstraints", "InfeasibleOrUnbounded")


def infeasible_failures(log) -> int:
    """Failed samples whose status says eq. (13) was infeasible."""
    return sum(failure_counts(log).get(name, 0) for name in INFEASIBLE_STATUSES)


def solver_warning(controller, solver, log, threshold):
    """A warning when the MPC fell back, or its SQP did not converge, in more
    than ``threshold`` (a share) of the samples of ``controller``'s run, or
    None.

    It names the solver, the samples and their statuses and says what to try.
    """
    samples = log["mpc_diagnostics"].shape[0]
    failures = failure_counts(log)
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


def deadline_warning(controller, solver, log, deadline, derivatives, worker):
    """A warning when some sample of ``controller``'s run took longer than
    ``deadline`` [s] (``log.step_ms``, hand-over waits excluded), or None.

    It names the misses, the measured p99 and maximum, and what makes a
    sample faster (``derivatives``: the model's, ``model.derivatives``;
    ``worker``: ``learning.training_worker``)."""
    step_ms = np.asarray(log.step_ms)
    budget_ms = 1e3 * deadline
    misses = int(np.sum(step_ms > budget_ms))
    if misses == 0:
        return None
    fixes = [] if solver == "daqp" else ["--solver daqp (one condensed QP a sample)"]
    if derivatives == "autodiff":
        fixes.append(
            "derivatives that compile: the model's f and g traced symbolically "
            "(no Python if/min/max on the state), or jacobians: null for a Drake model"
        )
    if worker == "thread" and "training_diagnostics" in log.signals:
        fixes.append(
            "learning.training_worker: process (a round then shares no "
            "interpreter with the loop)"
        )
    fixes.append("a longer deadline")
    return (
        f"{misses} of {step_ms.size} samples of {controller} missed their "
        f"{budget_ms:g} ms deadline (p99 {np.percentile(step_ms, 99):.1f} ms, max "
        f"{step_ms.max():.1f} ms, solver {solver}). To fix it: "
        + "; ".join(fixes)
        + "."
    )
