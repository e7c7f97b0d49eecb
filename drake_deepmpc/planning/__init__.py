"""The reference planner: Algorithm 2 (eq. 8) on the tightened sets X_r and
U_r, and where its re-plans run. Plain objects below the systems: the
reference governor holds one, its worker process plans with a pickled copy,
and a test or a study calls it without a Context."""

from drake_deepmpc.planning.reference_planner import (
    InfeasibleReferenceError,
    ReferencePlan,
    ReferencePlanner,
    reference_preview,
)
from drake_deepmpc.planning.sets import (
    REFUSAL_REASONS,
    reduced_input_bounds,
    setpoint_problem,
    tightened_sets,
)

__all__ = [
    "REFUSAL_REASONS",
    "InfeasibleReferenceError",
    "ReferencePlan",
    "ReferencePlanner",
    "reduced_input_bounds",
    "reference_preview",
    "setpoint_problem",
    "tightened_sets",
]
