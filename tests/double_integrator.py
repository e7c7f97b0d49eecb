"""A planar double integrator for the tests: the discrete model (the exact
zero-order-hold discretization, so a continuous plant at the samples equals
the discrete one) and the continuous-time plant."""

import numpy as np
from paper import paper_controller, paper_mpc
from pydrake.systems.framework import BasicVector, LeafSystem

from drake_deepmpc.config import replace
from drake_deepmpc.models.control_affine import ControlAffineModel


class DoubleIntegrator(ControlAffineModel):
    """State [p_x, p_y, v_x, v_y], input the accelerations; h = 0 unless
    ``disturbance`` is given (a constant matched one)."""

    def __init__(self, time_step=0.1, disturbance=(0.0, 0.0), **kwargs):
        Ts = time_step
        self._g = np.vstack([0.5 * Ts**2 * np.eye(2), Ts * np.eye(2)])
        self._A = np.block([[np.eye(2), Ts * np.eye(2)], [np.zeros((2, 2)), np.eye(2)]])
        self.disturbance = np.asarray(disturbance, dtype=float)
        super().__init__(
            time_step=Ts,
            state_lower=[-2.0, -2.0, -2.0, -2.0],
            state_upper=[2.0, 2.0, 2.0, 2.0],
            u_max=1.0,
            initial_state=[-1.0, 0.5, 0.0, 0.0],
            state_setpoint=[0.0, 0.0, 0.0, 0.0],
            input_setpoint=[0.0, 0.0],
            **kwargs,
        )

    def f(self, x):
        return self._A @ x

    def g(self, x):
        return self._g

    def h(self, x):
        return self.disturbance + 0.0 * x[:2]


def double_integrator_config(**mpc):
    """A tube-MPC config sized for the double integrator."""
    return replace(
        paper_controller(),
        learning_authority=0.0,
        mpc=paper_mpc(
            horizon=10,
            state_weights=[1.0] * 4,
            input_weights=[0.1, 0.1],
            terminal_weights=[10.0] * 4,
            solver="clarabel",
            **mpc,
        ),
    )


class ContinuousDoubleIntegrator(LeafSystem):
    """ṗ = v, v̇ = S⁻¹τ + h, with continuous state; ports as
    :class:`~drake_deepmpc.world.plant.ControlAffinePlant`'s."""

    def __init__(self, model):
        super().__init__()
        self.model = model
        self.DeclareContinuousState(BasicVector(model.initial_state))
        self.DeclareVectorInputPort("control", 2)
        self.DeclareVectorOutputPort(
            "state", 4, self._state, prerequisites_of_calc={self.xc_ticket()}
        )
        self.DeclareVectorOutputPort(
            "disturbance",
            2,
            lambda c, out: out.SetFromVector(self.model.h(self._x(c))),
            prerequisites_of_calc={self.xc_ticket()},
        )

    def _x(self, context):
        return context.get_continuous_state_vector().CopyToVector()

    def DoCalcTimeDerivatives(self, context, derivatives):  # noqa: N802 (Drake)
        x = self._x(context)
        u = self.model.from_actuation(self.get_input_port(0).Eval(context))
        derivatives.get_mutable_vector().SetFromVector(
            np.concatenate([x[2:], u + self.model.h(x)])
        )

    def _state(self, context, output):
        output.SetFromVector(self._x(context))
