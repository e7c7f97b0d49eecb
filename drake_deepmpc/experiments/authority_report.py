"""The learning-authority report printed after every run: is learning
starved, or did the MPC lose the authority it needs?"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from drake_deepmpc.experiments.solver_report import infeasible_failures
from drake_deepmpc.learning.disturbance_bounds import (
    UNMATCHED_SHARE_WARNING,
    disturbance_report,
)
from drake_deepmpc.planning.sets import reduced_input_bounds
from drake_deepmpc.systems.adaptive_output_layer import LearningDiagnostics
from drake_deepmpc.validation import box_text

#: Above this share of samples with an active projection, learning is starved.
STARVED_PROJECTION_SHARE = 0.5


@dataclass
class AuthorityReport:
    """What one run says about its learning authority u^a_max."""

    ua_max: float
    projection_active_fraction: float
    estimated_ua_max: float  # Algorithm 1 on the run's own (x_t, u_t) data
    mpc_failures: int  # samples in which eq. (13) was infeasible
    warnings: list = field(default_factory=list)
    binding: str = ""  # which bound limits u^a, in words
    # The run's model error outside range(g) (DisturbanceReport), which no
    # u^a can cancel; NaN when the run has no data.
    unmatched_share: float = float("nan")

    @property
    def starved(self):
        """Learning lacked authority (the paper's 0.6 case)."""
        return any(w.startswith("learning is starved") for w in self.warnings)

    @property
    def unmatched(self):
        """The model error is largely outside range(g): Deep MPC keeps a
        tracking floor that no authority removes."""
        return self.unmatched_share > UNMATCHED_SHARE_WARNING

    @property
    def mpc_short_of_authority(self):
        """The MPC failed with too little of U left to it."""
        return any(w.startswith("the MPC failed") for w in self.warnings)

    def text(self):
        """The report in plain words, warnings last."""
        lines = [
            f"learning authority u^a_max = {self.ua_max:.4g}: projection active in "
            f"{100 * self.projection_active_fraction:.0f} % of the samples; "
            "Algorithm 1 on this run's data gives u^a_max = "
            f"{self.estimated_ua_max:.4g}, of the model error "
            f"{100 * self.unmatched_share:.1f} % unmatched"
        ]
        if self.binding:
            lines.append(self.binding)
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)


def authority_report(model, log, ua_max, projection=None) -> AuthorityReport:
    """Builds the report of a Deep MPC run from its log.

    Learning is *starved* when the projection (eq. 15) was active in more than
    half the samples and the run's own data ask for more authority than it
    had: u^a saturates and the buffer's labels lose their relation to x (the
    paper's 0.6 case). The MPC is *short of authority* when eq. (13) was
    infeasible while u^a_max took more than the run's data need, leaving Ū
    too small. Other solver failures are the solver's, not the authority's
    (:mod:`~drake_deepmpc.experiments.solver_report` reports them). The
    model error is *unmatched* when much of it lies outside range(g(x))
    (:class:`~drake_deepmpc.learning.disturbance_bounds.DisturbanceReport`):
    no u^a cancels that part, whatever the authority. Given the layer's
    ``projection``, the report says which bound limits u^a.

    Args:
        model: The controller's model.
        log: The run's :class:`~drake_deepmpc.closed_loop.SimulationLog`.
        ua_max: The run's learning authority u^a_max.
        projection: The output layer's
            :class:`~drake_deepmpc.learning.adaptation.Projection`, or None.
    """
    mpc_failures = infeasible_failures(log)
    active = LearningDiagnostics(log["learning_diagnostics"].T).projection_active
    share = float(np.mean(active))
    # The report says it in its text; a Python warning too would say it twice.
    data = disturbance_report([(log.states, log["control"])], model, warn=False)
    estimate = data.ua_max
    report = AuthorityReport(ua_max, share, estimate, int(mpc_failures))
    report.unmatched_share = data.unmatched_share
    if projection is not None and ua_max > 0:
        report.binding = _binding(model, log, ua_max, share, projection)
    if share > STARVED_PROJECTION_SHARE and ua_max < estimate:
        report.warnings.append(
            f"learning is starved: u^a saturated in {100 * share:.0f} % of the "
            f"samples. Raise the learning authority to at least {estimate:.3g} "
            f"(now {ua_max:.3g}), e.g. with --ua-max auto."
        )
    if mpc_failures > 0 and ua_max > estimate:
        report.warnings.append(
            f"the MPC failed in {mpc_failures} samples (infeasible) with only Ū = "
            f"{_reduced_box(model, ua_max)} of U = "
            f"{box_text(model.input_lower, model.input_upper)} left to it. Lower the "
            f"learning authority towards {estimate:.3g} (now {ua_max:.3g})."
        )
    if data.unmatched:
        report.warnings.append(data.warning())
    return report


def _binding(model, log, ua_max, share, projection):
    peak = float(np.max(np.abs(log["learning_control"])))
    u = log["control"]
    on_edge = (u >= model.input_upper - 1e-9) | (u <= model.input_lower + 1e-9)
    saturated = int(np.sum(np.any(on_edge, axis=1)))
    text = f"u^a peaked at {peak:.3g} = {peak / ua_max:.2f}·u^a_max; "
    if share <= STARVED_PROJECTION_SHARE:
        text += "no bound held it most of the time"
    elif projection.kind == "l1":
        text += (
            "the bound that binds is the projection's, ||k_i||_1 <= u^a_max, which "
            "u^a can reach"
        )
    else:
        text += (
            f"the bound that binds is eq. (16)'s ball, ||k_i||_2 <= W̄ = "
            f"{projection.radius:.3g}: on the bias a column reaches only "
            f"{projection.radius / ua_max:.2f}·u^a_max (--projection l1 gives u^a "
            "its whole authority)"
        )
    return text + f"; u = u^a + u^m was on the edge of U in {saturated} samples."


def infeasible_report(model, ua_max, error) -> AuthorityReport:
    """The report of a run the reference governor refused (eq. 8 infeasible
    in the tightened U_r ⊂ Ū): the MPC had too little authority left.

    Args:
        model: The controller's model.
        ua_max: The run's learning authority u^a_max.
        error: The governor's error, quoted in the warning.
    """
    report = AuthorityReport(ua_max, float("nan"), float("nan"), 0)
    report.warnings.append(
        f"the MPC failed before it started: with u^a_max = {ua_max:.3g} only Ū = "
        f"{_reduced_box(model, ua_max)} is left and the reference governor found no "
        f"trajectory. Lower the learning authority. ({error})"
    )
    return report


def _reduced_box(model, ua_max):
    return box_text(*reduced_input_bounds(model, ua_max))
