"""The online tracking MPC of Deep MPC, eqs. (9)–(13)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from pydrake.common.containers import namedview
from pydrake.solvers import SolutionResult

from drake_deepmpc.numerics import all_finite
from drake_deepmpc.optimization import make_trajectory_program
from drake_deepmpc.planning.sets import reduced_input_bounds
from drake_deepmpc.systems.context_scratch import (
    declare_context_scratch,
    declare_program_scratch,
)
from drake_deepmpc.systems.sampled_system import SampledSystem
from drake_deepmpc.systems.state_input import eval_state

#: The ``mpc_diagnostics`` output port: ``solved`` (1 when the solver reported
#: success, 0 when u^m_t is the fallback), ``status`` (see :func:`status_name`),
#: ``solve_time_ms`` (the whole sample, set-up included), ``cost`` (V_m of
#: eq. 9, NaN on a fallback) and ``failures`` (failed samples so far,
#: this one included).
MpcDiagnostics = namedview(
    "MpcDiagnostics", ["solved", "status", "solve_time_ms", "cost", "failures"]
)

#: ``status`` codes beside Drake's `SolutionResult` values (which are <= 0).
SOLVER_RAISED = 1
STATE_NOT_FINITE = 2
SOLUTION_NOT_FINITE = 3
#: An SQP (or a !Qp with a tolerance) that stopped on its iteration limit,
#: not its step tolerance. Its last iterate is applied, not the fallback:
#: it is a QP solution, inside U and Ū, on dynamics linearized about the
#: previous iterate, and closer to the NLP's solution than the shifted
#: previous plan; ``solved`` stays 1 and the status counts it.
NOT_CONVERGED = 4
_OWN_STATUS_NAMES = {
    SOLVER_RAISED: "SolverRaised",
    STATE_NOT_FINITE: "StateNotFinite",
    SOLUTION_NOT_FINITE: "SolutionNotFinite",
    NOT_CONVERGED: "NotConverged",
}

# How far (in samples) a solve's time may lie from k·Ts and still be sample k.
_SAMPLE_TOLERANCE = 1e-6


class OffSampleSolveError(RuntimeError):
    """The MPC was asked for u at a time between two samples k·Ts."""


def status_name(code) -> str:
    """The name of a ``status`` code: a `SolutionResult` without its ``k``
    (e.g. "IterationLimit"), or one of this module's own.

    Args:
        code: An :class:`MpcStep`'s ``status`` (an int, or a float read
            back from ``mpc_diagnostics``).
    """
    code = int(code)
    if code in _OWN_STATUS_NAMES:
        return _OWN_STATUS_NAMES[code]
    return SolutionResult(code).name.removeprefix("k")


@dataclass
class MpcStep:
    """One sample of the tracking MPC."""

    control: np.ndarray  # u^m_t, (m,)
    states: np.ndarray  # predicted x_{t..t+N|t}, (N+1, n)
    inputs: np.ndarray  # predicted u_{t..t+N−1|t}, (N, m)
    solved: bool  # the solver reported success
    status: int  # see status_name()
    solve_time: float  # wall time [s] of the whole sample, set-up included
    cost: float  # V_m (eq. 9); NaN when the solve failed
    iterations: int = 0  # the solver's QPs (SQP modes), 1 for an NLP, 0 unsolved
    failures: int = 0  # failed samples so far, this one included (in a Context)


def first_input_bounds(model, learning_control):
    """Eq. (10): u_{t|t} ∈ U − u^a_t, i.e. [input_lower − u^a, input_upper −
    u^a] per component.

    Args:
        model: The :class:`~drake_deepmpc.models.ControlAffineModel` whose
            box U is shifted.
        learning_control: u^a_t.

    Returns:
        (lower, upper) of u_{t|t}.
    """
    return model.input_lower - learning_control, model.input_upper - learning_control


def shifted_guess(
    model, x, learning_control, input_reference, previous, u_bar, bounds=None
):
    """The warm start: the previous plan's inputs shifted by one step (u^r
    before any plan), clipped into eq. (10) (``bounds``, when the caller has
    them: :func:`first_input_bounds`) and Ū (``u_bar``: its (lower, upper),
    :func:`reduced_input_bounds`), rolled out from x with f̄.

    Args:
        model: The model the program plans with (its ``nominal_rollout``).
        x: The state x_t rolled out from.
        learning_control: u^a_t, for eq. (10) when ``bounds`` is None.
        input_reference: u^r_{t..t+N−1}, (N, m), the guess before any plan.
        previous: The previous sample's plan ``(states, inputs)``, or None.
        u_bar: Ū's (lower, upper), for the inputs after the first.
        bounds: Eq. (10)'s (lower, upper) of u_{t|t}, or None to compute
            them.

    Returns:
        (states (N+1, n), inputs (N, m)).
    """
    if previous is None:
        inputs = np.array(input_reference, dtype=float)
    else:
        inputs = np.concatenate((previous[1][1:], previous[1][-1:]), dtype=float)
    lower0, upper0 = bounds or first_input_bounds(model, learning_control)
    # np.minimum/np.maximum, not np.clip: the same values at a third of the
    # cost on arrays this small.
    later = inputs[1:]
    np.minimum(np.maximum(later, u_bar[0], out=later), u_bar[1], out=later)
    inputs[0] = np.minimum(np.maximum(inputs[0], lower0), upper0)
    return model.nominal_rollout(x, inputs), inputs


class TrackingMPC(SampledSystem):
    """Tracks the governor's reference with the learning control's authority
    removed from the first input (eq. 10).

    .. pydrake_system::

        name: TrackingMPC
        input_ports:
        - state
        - learning_control (optional)
        - state_reference
        - input_reference
        output_ports:
        - mpc_control
        - mpc_diagnostics
        - predicted_states

    Each sample solves eq. (13): minimize eq. (9),
    Σ_{i<N} ||x_{t+i|t} − x^r_{t+i}||²_Q + ||u_{t+i|t} − u^r_{t+i}||²_R +
    (x_{t+N|t} − x^r_{t+N})ᵀ Q_f (x_{t+N|t} − x^r_{t+N}), subject to
    x_{t|t} = x_t (eq. 10a), u_{t|t} + u^a_t ∈ U (eq. 10), the nominal dynamics
    (eq. 11) and u_{t+i|t} ∈ Ū for i ≥ 1 (eq. 12). Each Context has its own
    ``MathematicalProgram`` (:meth:`get_program`), built once; a sample
    changes only the bounds of x_{t|t} and u_{t|t}, the cost's reference and
    the initial guess (the previous plan shifted by one step, rolled out from
    x_t).

    ``mpc.solver`` names the backend
    (:mod:`~drake_deepmpc.optimization.backends`): ``!Snopt``/``!Ipopt``
    solve the NLP with the exact dynamics; ``!Qp`` (the real-time mode)
    linearizes them about that initial guess and solves one QP, or up to
    ``iterations`` QPs, each re-linearized about the last solution, stopping
    once a step is below ``tolerance``; ``!Sqp`` (the default) adds the
    exact Hessian of the Lagrangian to those QPs, so the SQP converges
    quadratically (see
    :class:`~drake_deepmpc.optimization.sqp.LinearizedTrajectoryProgram`).
    A QP solver ``daqp`` condenses each QP into the inputs; ``clarabel`` and
    ``osqp`` solve it whole. An SQP that stops on its iteration limit applies
    its last iterate with the status ``NotConverged``.

    Ports: ``learning_control`` (u^a_t) reads as zero when unconnected;
    ``state_reference`` stacks x^r_{t..t+N} ((N+1)·n) and
    ``input_reference`` u^r_{t..t+N−1} (N·m); ``predicted_states`` stacks
    x_{t..t+N|t}; ``mpc_diagnostics`` is an :data:`MpcDiagnostics`
    [solved, status, solve_time_ms, cost, failures]. Outputs are direct
    feedthrough of ``state``, ``learning_control`` and the references (no
    extra sample of delay). If the solver fails or raises, or x_t is not
    finite, u^m is the next input of the previous plan (or u^r_t before any
    plan), clipped into eq. (10), and ``solved`` = 0 says so; the loop goes on.
    A solve asked for between two samples k·Ts raises
    :class:`OffSampleSolveError` (a continuous plant wired without a hold:
    see ``continuous_plant`` of the controllers).

    Args:
        model: The :class:`ControlAffineModel`.
        mpc: The ``mpc`` section, its weights resolved for ``model`` (the
            controllers resolve the config once).
        learning_authority: u^a_max, which Ū leaves to u^a.

    Attributes:
        u_bar: Ū as (lower, upper) m-vectors (:func:`reduced_input_bounds`).
    """

    def __init__(self, model, mpc, learning_authority):
        super().__init__(model.time_step)
        self.model = model
        self.horizon = N = mpc.horizon
        self._mpc_config = mpc
        self.backend = mpc.backend()
        n, m = model.num_states, model.num_inputs
        self.u_bar = reduced_input_bounds(model, learning_authority)
        self._program = declare_program_scratch(self, self.make_program)
        # The sample interval and time of the last solve between samples, per
        # Context: scratch like the program, read only to refuse a second one.
        self._off_sample = declare_context_scratch(
            self, dict, "the last off-sample solve's interval and time"
        )

        self._state_port = self.DeclareVectorInputPort("state", n)
        self._learning_port = self.DeclareVectorInputPort("learning_control", m)
        self._xref_port = self.DeclareVectorInputPort("state_reference", (N + 1) * n)
        self._uref_port = self.DeclareVectorInputPort("input_reference", N * m)
        self.declare_memory(
            plan_states=(N + 1) * n, plan_inputs=N * m, has_plan=1, failures=1
        )
        self.DeclareInitializationDiscreteUpdateEvent(self._check_backend)
        self.declare_step(
            "tracking MPC solve",
            [self._state_port, self._learning_port, self._xref_port, self._uref_port],
        )
        self.declare_step_output("mpc_control", m, lambda step: step.control)
        self.declare_step_output(
            "mpc_diagnostics", len(MpcDiagnostics.get_fields()), _diagnostics
        )
        self.declare_step_output(
            "predicted_states", (N + 1) * n, lambda step: step.states.ravel()
        )

    def make_program(self):
        """A new trajectory program of eq. (13), with Ū on u_{t+i|t}, i >= 1,
        for the backend ``mpc.solver`` names."""
        mpc = self._mpc_config
        # The program evaluates a model of its own: one per Context, as the
        # program is, so that two Contexts never share a Drake model's scratch.
        program = make_trajectory_program(
            self.model.with_own_scratch(),
            self.horizon,
            np.diag(mpc.state_weights),
            np.diag(mpc.input_weights),
            np.diag(mpc.terminal_weights),
            self.backend,
        )
        for i in range(1, self.horizon):
            program.set_input_bounds(i, *self.u_bar)
        # x_0 pinned from the first sample on: what a condensed backend needs.
        x0 = np.asarray(self.model.initial_state, dtype=float)
        program.set_state_bounds(0, x0, x0)
        return program

    def get_program(self, context):
        """The program that ``context``'s samples solve (its own; see
        :meth:`make_program`). Change it to extend the MPC, e.g. with a
        constraint: every later sample of that Context solves the change.
        A condensed backend (``mpc.solver`` sqp or daqp) solves only the
        package's own program: a program extended under one fails at
        initialization, naming a backend that solves it whole.

        Args:
            context: This system's Context.
        """
        return self._program(context)

    def _check_backend(self, context, discrete_state):
        self.get_program(context).check_backend()
        discrete_state.SetFrom(context.get_discrete_state())

    def solve(
        self,
        x,
        learning_control,
        state_reference,
        input_reference,
        previous=None,
        program=None,
    ):
        """One MPC sample as a pure function of its arguments.

        Args:
            x: Measured state x_t.
            learning_control: u^a_t.
            state_reference: x^r_{t..t+N}, (N+1, n).
            input_reference: u^r_{t..t+N−1}, (N, m).
            previous: The previous sample's plan ``(states, inputs)``, or None.
            program: The program to solve (from :meth:`make_program`); a new
                one when None.

        Returns:
            An :class:`MpcStep`.
        """
        start = time.perf_counter()
        x = np.asarray(x, dtype=float)
        # A non-finite u^a never enters the bounds (the layer outputs zero
        # then). No clipping: U − u^a always has U's widths, and the adder
        # applies u^a as it is, so u^a + u^m ∈ U needs the bounds of the very
        # u^a the plant gets.
        ua = np.asarray(learning_control, dtype=float)
        if not all_finite(ua):
            ua = np.nan_to_num(ua, nan=0.0, posinf=0.0, neginf=0.0)
        lower0, upper0 = first_input_bounds(self.model, ua)
        measured = all_finite(x)
        x_guess = x if measured else np.asarray(state_reference[0], dtype=float)
        program = program or self.make_program()
        guess_x, guess_u = shifted_guess(
            program.model,
            x_guess,
            ua,
            input_reference,
            previous,
            self.u_bar,
            (lower0, upper0),
        )
        solution, status = None, STATE_NOT_FINITE
        if measured:
            program.set_state_bounds(0, x, x)
            program.set_input_bounds(0, lower0, upper0)
            program.set_reference(state_reference, input_reference)
            try:
                solution = program.solve(guess_x, guess_u, rollout=True)
            except (RuntimeError, ValueError):  # a failed sample, not a crash
                status = SOLVER_RAISED
            else:
                status = solution.status
                if status == SolutionResult.kSolutionFound and not solution.success:
                    status = SOLUTION_NOT_FINITE
                elif solution.success and not solution.converged:
                    status = NOT_CONVERGED
        if solution is not None and solution.success:
            # Clip away the solver's constraint tolerance: u ∈ U exactly.
            control = np.minimum(np.maximum(solution.inputs[0], lower0), upper0)
            return MpcStep(
                control,
                solution.states,
                solution.inputs,
                True,
                status,
                time.perf_counter() - start,
                solution.cost,
                solution.iterations,
            )
        # Fall back to the shifted previous plan (or u^r_t), which the
        # clipping above already put inside eq. (10) and Ū.
        return MpcStep(
            guess_u[0].copy(),
            guess_x,
            guess_u,
            False,
            status,
            time.perf_counter() - start,
            np.nan,
        )

    def previous_plan(self, context):
        """The plan stored in ``context`` as ``(states, inputs)``, or None.

        Args:
            context: This system's Context.
        """
        return self._plan(self.memory(context))

    def failure_count(self, context):
        """Number of failed samples before the context's current one.

        Args:
            context: This system's Context.
        """
        return int(self.memory(context).failures[0])

    def _plan(self, memory):
        if not memory.has_plan[0]:
            return None
        n, m = self.model.num_states, self.model.num_inputs
        return memory.plan_states.reshape(-1, n), memory.plan_inputs.reshape(-1, m)

    def _learning_control(self, context):
        if self._learning_port.HasValue(context):
            return self._learning_port.Eval(context)
        return np.zeros(self.model.num_inputs)

    def _check_sample_time(self, context):
        # Between samples nothing of the algorithm needs u. One request there
        # is a user reading an output after AdvanceTo(t); a second one at
        # another time of the same interval is an integrator reading
        # ``control`` at each substep, each a new solve from a new x.
        t, Ts = context.get_time(), self.model.time_step
        if abs(t / Ts - round(t / Ts)) <= _SAMPLE_TOLERANCE:
            return
        record = self._off_sample(context)
        interval = math.floor(t / Ts)
        repeated = record.get("interval") == interval and record.get("time") != t
        record.update(interval=interval, time=t)
        if repeated:
            raise OffSampleSolveError(
                f"the tracking MPC was asked to solve at t = {t!r} s, between "
                f"the samples k·Ts (Ts = {Ts} s): a continuous-time plant reads "
                "the controller's control at every integrator substep, which "
                "would re-solve the MPC each time. Build the controller with "
                "continuous_plant=True (it then holds u_k over [t_k, t_{k+1}) "
                "with a ZeroOrderHold), or put a ZeroOrderHold of period Ts "
                "between the controller and the plant."
            )

    def calc_step(self, context, memory):
        x = eval_state(self, self._state_port, context)
        self._check_sample_time(context)
        N, n, m = self.horizon, self.model.num_states, self.model.num_inputs
        step = self.solve(
            x,
            self._learning_control(context),
            self._xref_port.Eval(context).reshape(N + 1, n),
            self._uref_port.Eval(context).reshape(N, m),
            self._plan(memory),
            self.get_program(context),
        )
        step.failures = int(memory.failures[0]) + (not step.solved)
        return step

    def update_memory(self, context, step, memory):
        memory.plan_states = step.states.ravel()
        memory.plan_inputs = step.inputs.ravel()
        memory.has_plan = 1.0
        memory.failures = step.failures


def _diagnostics(step):
    # In MpcDiagnostics' field order.
    return np.array(
        [
            step.solved,
            int(step.status),
            1e3 * step.solve_time,
            step.cost,
            step.failures,
        ],
        dtype=float,
    )
