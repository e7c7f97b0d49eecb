"""The optimization layer: the trajectory problem, held once as a Drake
`MathematicalProgram`, and the backends that solve it.

- :mod:`~drake_deepmpc.optimization.problem`: variables, box bounds and the
  tracking cost (what a user sees and extends);
- :mod:`~drake_deepmpc.optimization.nlp`: the exact dynamics (SNOPT, IPOPT);
- :mod:`~drake_deepmpc.optimization.sqp`: the linearized dynamics, the
  real-time iteration and the exact-Hessian SQP;
- :mod:`~drake_deepmpc.optimization.condensing`: a QP condensed into the
  inputs, solved by DAQP;
- :mod:`~drake_deepmpc.optimization.backends`: the backends by name.
"""

from drake_deepmpc.optimization.backends import Ipopt, Qp, Snopt, Sqp
from drake_deepmpc.optimization.nlp import TrajectoryProgram
from drake_deepmpc.optimization.sqp import LinearizedTrajectoryProgram


def make_trajectory_program(model, horizon, Q, R, Qf, backend):
    """The program ``backend`` solves: the NLP for :class:`Snopt` and
    :class:`Ipopt`, the linearized one for :class:`Sqp` and :class:`Qp`.

    Args:
        model: A :class:`~drake_deepmpc.models.ControlAffineModel`.
        horizon: N.
        Q: Stage state weight (n x n).
        R: Stage input weight (m x m).
        Qf: Terminal weight (n x n); zeros for none.
        backend: An :class:`Sqp`, :class:`Qp`, :class:`Snopt` or :class:`Ipopt`.
    """
    if isinstance(backend, (Sqp, Qp)):
        return LinearizedTrajectoryProgram(model, horizon, Q, R, Qf, backend)
    return TrajectoryProgram(model, horizon, Q, R, Qf, backend)


__all__ = [
    "Ipopt",
    "LinearizedTrajectoryProgram",
    "Qp",
    "Snopt",
    "Sqp",
    "TrajectoryProgram",
    "make_trajectory_program",
]
