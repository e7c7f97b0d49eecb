"""The one-step map of a Drake `System` in one scalar type: the system's
copy, a Context with its input port fixed once, and the rate (ẋ or the next
state) at one knot or, for double, at a batch of knots in one C++ call."""

from __future__ import annotations

import numpy as np
from pydrake.common import Parallelism
from pydrake.systems.analysis import (
    BatchEvalTimeDerivatives,
    BatchEvalUniquePeriodicDiscreteUpdate,
)

# One thread: the batch runs inside a control sample, next to a training
# thread, and must give the same bits every run.
_SERIAL = Parallelism(1)


class SystemEvaluator:
    """One scalar type's copy of the system, a context with its input port
    fixed once, and the one-step map in that scalar type.

    Args:
        system: The system in the evaluator's scalar type.
        context: A context of ``system``, which the evaluator overwrites.
        input_port_index: The index of the input u.
        continuous: Whether the state is continuous (else one discrete group).
        dtype: The scalar type of the input: ``float`` or ``object``
            (AutoDiffXd, Expression).
    """

    def __init__(self, system, context, input_port_index, continuous, dtype):
        self.system = system
        self.context = context
        self.continuous = continuous
        self.dtype = dtype
        port = system.get_input_port(input_port_index)
        self.input_port_index = port.get_index()
        zeros = np.zeros(port.size()).astype(dtype)
        self._input = port.FixValue(context, zeros)
        if continuous:
            self._derivatives = system.AllocateTimeDerivatives()

    def clone(self):
        """An evaluator of the same system and parameters in a context of its own."""
        return SystemEvaluator(
            self.system,
            self.context.Clone(),
            self.input_port_index,
            self.continuous,
            self.dtype,
        )

    def rate(self, x, tau):
        """ẋ (continuous) or x_{t+1} (discrete) at (x, τ).

        Args:
            x: The state, an n-vector of the evaluator's scalar type.
            tau: The system's input τ, of the evaluator's scalar type.
        """
        self._input.GetMutableData().get_mutable_value().SetFromVector(tau)
        if self.continuous:
            self.context.SetContinuousState(x)
            self.system.CalcTimeDerivatives(self.context, self._derivatives)
            return self._derivatives.CopyToVector()
        self.context.SetDiscreteState(x)
        return (
            self.system.EvalUniquePeriodicDiscreteUpdate(self.context)
            .get_vector(0)
            .CopyToVector()
        )

    def rates(self, X, T):
        """:meth:`rate` at every row of X (K, n), T (K, m), in one batch call
        (double only).

        Args:
            X: States, one per row (K, n).
            T: The system's inputs τ, one per row (K, m).
        """
        args = (
            self.system,
            self.context,
            np.zeros((1, len(X))),
            np.asfortranarray(X.T),
            np.asfortranarray(T.T),
        )
        if self.continuous:
            rates = BatchEvalTimeDerivatives(*args, self.input_port_index, _SERIAL)
        else:
            rates = BatchEvalUniquePeriodicDiscreteUpdate(
                *args, 1, self.input_port_index, _SERIAL
            )
        return rates.T
