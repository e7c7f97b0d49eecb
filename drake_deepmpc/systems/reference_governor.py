"""The reference governor: Algorithm 2, eq. (8), on tightened constraints,
as a System: its ports, the plan in the Context and the switch to a
re-plan. The planning itself is :mod:`drake_deepmpc.planning`'s."""

from __future__ import annotations

import numpy as np
from pydrake.common.containers import namedview
from pydrake.systems.framework import EventStatus

from drake_deepmpc.planning.reference_planner import (
    ReferencePlan,
    ReferencePlanner,
    reference_preview,
)
from drake_deepmpc.planning.replanning import ReplanDispatch, ReplanJob
from drake_deepmpc.planning.sets import REFUSAL_REASONS
from drake_deepmpc.systems.context_scratch import (
    declare_context_scratch,
    declare_model_scratch,
)
from drake_deepmpc.systems.sampled_system import SampledSystem
from drake_deepmpc.systems.state_input import eval_state

_REASON_WORDS = {
    "nonfinite": "not finite",
    "outside": "outside X_r",
    "not_equilibrium": "not an equilibrium held inside U_r",
    "unreachable": "unreachable (eq. 8 found no trajectory)",
}

#: The ``governor_diagnostics`` output port (and the governor's bookkeeping):
#: the sample ``step`` t, the step ``plan_start`` at which the current plan
#: starts (0, or that of the last re-plan), ``plan_cost`` (eq. 8),
#: ``fallback_plans`` (plans, the initial one included, that the fallback NLP
#: solver found after the exact SQP did not converge); ``refusal``, why the
#: ``target`` on the port now is refused, the position of its reason in
#: :data:`~drake_deepmpc.planning.sets.REFUSAL_REASONS` plus one (0: it is
#: the plan's, or pending), and ``refused_<reason>`` the targets refused so far
#: for each reason, each new value once however many samples it stays on the
#: port (the samples are those with ``refusal`` > 0); ``replan_switch``, the
#: sample at which the pending re-plan switches in (0: none). Measurements of
#: the wall clock, which nothing else reads: ``replan_ms_max`` (the longest
#: re-plan), ``replan_overruns`` (background re-plans longer than their
#: window ``governor.replan_delay``·Ts) and ``replan_wait_ms`` (how long
#: switch samples have waited for their re-plan, in total).
GovernorDiagnostics = namedview(
    "GovernorDiagnostics",
    [
        "step",
        "plan_start",
        "plan_cost",
        "fallback_plans",
        "refusal",
        *(f"refused_{reason}" for reason in REFUSAL_REASONS),
        "replan_switch",
        "replan_ms_max",
        "replan_overruns",
        "replan_wait_ms",
    ],
)


class RefusedTargetWarning(RuntimeWarning):
    """A run's reference governor refused some targets (see
    :func:`refused_targets_warning`)."""


def refused_targets_warning(controller, diagnostics, time_step):
    """The end-of-run warning of a governor whose run refused targets or
    overran background re-plans, or None.

    Args:
        controller: The controller's name, for the text.
        diagnostics: The run's last :data:`GovernorDiagnostics` (or its
            vector).
        time_step: Ts [s], for the re-plan window.
    """
    book = GovernorDiagnostics(np.array(diagnostics[:], dtype=float))
    counts = {
        reason: int(getattr(book, f"refused_{reason}")) for reason in REFUSAL_REASONS
    }
    lines = []
    total = sum(counts.values())
    if total:
        reasons = ", ".join(
            f"{count} {_REASON_WORDS[reason]}"
            for reason, count in counts.items()
            if count
        )
        lines.append(
            f"the reference governor of {controller} refused {total} target"
            f"{'s' * (total != 1)} ({reasons}); the previous plan was kept each "
            "time. A target is taken when it is finite, inside X_r, an "
            "equilibrium of f̄ held by an input inside U_r and reachable within "
            "governor.horizon steps (governor_diagnostics.refusal flags the "
            "samples a refused target was on the port)."
        )
    overruns = int(book.replan_overruns)
    if overruns:
        lines.append(
            f"{overruns} background re-plan{'s' * (overruns != 1)} of {controller}'s "
            "reference governor took longer than their window (longest "
            f"{book.replan_ms_max:.0f} ms): in real time their switch samples "
            "waited for them. "
            "Raise governor.replan_delay (one sample is "
            f"{1e3 * time_step:g} ms)."
        )
    return "\n".join(lines) or None


def checked_default_plan(planner, plan=None) -> ReferencePlan:
    """``plan`` if it runs from the planner's model's x_0 to x^s over N_ref
    steps (ValueError naming ``default_plan`` otherwise), or with None that
    plan solved.

    Args:
        planner: The :class:`ReferencePlanner` whose model and N_ref the
            plan must match.
        plan: A precomputed :class:`ReferencePlan`, or None to solve eq. (8)
            from x_0 to x^s.

    Raises:
        ValueError: ``plan``'s states are not (N_ref+1, n) from x_0 to x^s.
    """
    model = planner.model
    if plan is None:
        return planner.plan(model.initial_state, model.state_setpoint)
    shape = (planner.horizon + 1, model.num_states)
    if (
        plan.states.shape != shape
        or not np.array_equal(plan.states[0], model.initial_state)
        or not np.allclose(plan.states[-1], model.state_setpoint, atol=1e-8)
    ):
        raise ValueError(
            f"default_plan has states of shape {plan.states.shape} from "
            f"{plan.states[0].tolist()}; allowed: {shape}, from x_0="
            f"{model.initial_state.tolist()} to x^s={model.state_setpoint.tolist()}"
        )
    return plan


def initial_book(planner, plan):
    """The :data:`GovernorDiagnostics` of a Context that starts on ``plan``.

    Args:
        planner: The :class:`ReferencePlanner` that solved ``plan``.
        plan: The :class:`ReferencePlan` started on.
    """
    book = GovernorDiagnostics(np.zeros(len(GovernorDiagnostics.get_fields())))
    book.plan_cost = plan.cost
    book.fallback_plans = planner.fell_back(plan)
    return book


def refuse(memory, book, reason, target):
    """Records the refusal of ``target`` for ``reason`` (one of
    :data:`~drake_deepmpc.planning.REFUSAL_REASONS`): counted in the book,
    flagged in ``refusal``, and the target kept so it is not checked again.

    Args:
        memory: The governor's memory, written.
        book: Its :data:`GovernorDiagnostics` view, written.
        reason: Why the target is refused.
        target: The refused x^s.
    """
    code = REFUSAL_REASONS.index(reason) + 1
    field = f"refused_{reason}"
    setattr(book, field, getattr(book, field) + 1)
    book.refusal = code
    memory.refused = np.concatenate([[code], target])


def held_plan(model, memory, book=None) -> ReferencePlan:
    """The plan a governor's ``memory`` holds.

    Args:
        model: The governor's model (n, m).
        memory: The governor's memory.
        book: Its :data:`GovernorDiagnostics`, when the caller has them.
    """
    n, m = model.num_states, model.num_inputs
    book = GovernorDiagnostics(memory.book) if book is None else book
    return ReferencePlan(
        memory.plan_states.reshape(-1, n),
        memory.plan_inputs.reshape(-1, m),
        float(book.plan_cost),
    )


class ReferenceGovernor(SampledSystem):
    """Plans (x^r, u^r) once by Algorithm 2 and outputs its preview each step.

    .. pydrake_system::

        name: ReferenceGovernor
        input_ports:
        - state
        - target (optional)
        output_ports:
        - state_reference
        - input_reference
        - governor_diagnostics

    At initialization it reads ``state`` (the plant's x_0) and solves eq. (8)
    from there to x^s with its :class:`ReferencePlanner` (:attr:`planner`):
    min Σ_{i<N} ||x_i − x^s||²_Q + ||u_i − u^s||²_R over the nominal
    dynamics f̄, with x_0 given, x_N = x^s, x_{i+1} ∈ X_r and u_i ∈ U_r, by
    ``governor.solver`` (the default: the exact-Hessian SQP, with SNOPT
    where it does not converge). ``state`` and ``target`` have no direct
    feedthrough: the outputs depend only on the plan and the step counter in
    the discrete state.

    When the optional ``target`` input (a new x^s) changes at sample t, the
    governor first checks it (:meth:`ReferencePlanner.target_problem`): a
    target that is not finite, lies outside X_r or is no equilibrium of f̄
    held inside U_r is refused. Otherwise it re-plans (the paper's tracking
    case) from the old plan's reference point at the switch sample s = t + 1
    + ``governor.replan_delay``, in the background, and the new plan is
    followed from s on; a re-plan that finds no trajectory refuses its target
    (unreachable). A refused target keeps the old plan and is counted once
    per new value: it costs nothing while it stays on the port. The plan at s
    is a function of the Context's state alone, so a run is the same however
    long the re-plan takes; a re-plan not done by s is waited for there (and
    counted in ``replan_overruns`` when it took longer than its window). One
    re-plan is pending at a time: a target that changes meanwhile is read
    after the switch. With ``replan_delay`` 0 the re-plan runs inside sample t
    and switches at t + 1.

    ``governor.replan_worker`` says where a background re-plan runs
    (:class:`~drake_deepmpc.planning.replanning.ReplanDispatch`): in the
    governor's one re-plan thread, or in one spawned worker process shared by
    every governor, which shares no interpreter lock with the loop (SNOPT's solve,
    which holds the lock for tens of ms at a time, then slows no sample). The
    worker plans with a pickled copy of the planner, on programs it builds
    once, and returns the same plan, to the bit. The model must pickle
    (checked at construction, a ``ValueError`` naming the field); a re-plan
    whose worker dies is solved in its switch sample instead (the same plan,
    that sample then long), and the next one starts a new worker.

    ``state_reference`` stacks x^r_{t..t+N} ((N+1)·n) and ``input_reference``
    stacks u^r_{t..t+N−1} (N·m), holding the final point past the plan's end;
    ``governor_diagnostics`` is a :data:`GovernorDiagnostics`. At
    initialization a ``target`` other than the model's x^s is checked as at
    run time and refused with a ``ValueError`` naming the cause; the model's
    x^s is checked so at construction. Each Context has its own programs for
    re-plans (the solver's and, for the SQP, the fallback's), built at
    initialization when ``target`` is connected.

    Args:
        model: The :class:`ControlAffineModel` (its f̄, X, U, x^s, u^s).
        planner: The :class:`ReferencePlanner` of ``model`` (eq. 8 on the
            governor's sets, the MPC's Q and R).
        governor: The ``governor`` section, resolved for ``model``
            (``replan_delay``, ``replan_worker``).
        preview_horizon: N, the MPC's horizon: the references' length.
        default_plan: The plan from x_0 to x^s if the caller has it (another
            controller's governor on the same model and config:
            :attr:`default_plan`); solved at construction otherwise.
    """

    def __init__(
        self,
        model,
        planner: ReferencePlanner,
        governor,
        preview_horizon,
        default_plan: ReferencePlan = None,
    ):
        super().__init__(model.time_step)
        self.model = model
        self.preview_horizon = N = preview_horizon
        self._planner = planner
        self._delay = governor.replan_delay
        # Before the default plan's solve: a model that cannot reach the
        # worker process is refused first.
        self._dispatch = ReplanDispatch(
            planner, governor.replan_worker if self._delay else "thread"
        )
        self._programs = declare_context_scratch(
            self, planner.make_programs, "solver scratch: a re-plan's programs"
        )
        # The targets' checks evaluate f and g: a Context's own model.
        self._checked_model = declare_model_scratch(self, model)
        self._replan_job = declare_context_scratch(
            self, ReplanJob, "the background re-plan of a Context's pending request"
        )

        n, m = model.num_states, model.num_inputs
        self._default_plan = plan = checked_default_plan(planner, default_plan)
        self.declare_memory(
            plan_states=plan.states.ravel(),
            plan_inputs=plan.inputs.ravel(),
            book=initial_book(self._planner, plan)[:],
            # The x^s of the plan in force.
            target=model.state_setpoint,
            # The pending re-plan: [x^r at its switch sample, its target].
            request=2 * n,
            # The last target refused: [its reason's code, the target].
            refused=1 + n,
        )
        self._state_port = self.DeclareVectorInputPort("state", n)
        self._target_port = self.DeclareVectorInputPort("target", n)
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        # Both reference outputs read one preview a sample; the step is
        # (x^r, u^r, the book), on the memory alone.
        self.declare_step("reference preview")
        self.declare_step_output("state_reference", (N + 1) * n, lambda s: s[0].ravel())
        self.declare_step_output("input_reference", N * m, lambda s: s[1].ravel())
        book_size = len(GovernorDiagnostics.get_fields())
        self.declare_step_output("governor_diagnostics", book_size, lambda s: s[2])

    @property
    def planner(self) -> ReferencePlanner:
        """The :class:`ReferencePlanner` that plans and re-plans."""
        return self._planner

    @property
    def default_plan(self) -> ReferencePlan:
        """The plan from the model's x_0 to x^s, which a Context starting
        there follows without solving eq. (8) again."""
        return self._default_plan

    def diagnostics(self, context):
        """The :data:`GovernorDiagnostics` of ``context`` (its output port's value).

        Args:
            context: This system's Context.
        """
        return GovernorDiagnostics(self.memory(context).book)

    def get_plan(self, context) -> ReferencePlan:
        """The plan held in ``context`` (the current one after any re-plan).

        Args:
            context: This system's Context.
        """
        return held_plan(self.model, self.memory(context))

    def _target_value(self, context):
        if self._target_port.HasValue(context):
            return self._target_port.Eval(context)
        return self.memory(context).target

    def _initialize(self, context, discrete_state):
        # A re-plan from an earlier run of this Context may still be solving
        # on its programs, which the plan below uses.
        self._replan_job(context).settle()
        if self._target_port.HasValue(context) and not self._dispatch.in_process:
            # Build the programs a re-plan solves now, as a real-time loop
            # allocates: not inside the first re-plan's sample. (The worker
            # process has its own; the Context's then serve only a re-plan
            # whose worker died.)
            self._programs(context)
        x0 = eval_state(self, self._state_port, context)
        target = self._target_value(context)
        at_setpoint = np.array_equal(target, self.model.state_setpoint)
        if not at_setpoint:
            problem = self._planner.target_problem(target, self._checked_model(context))
            if problem is not None:
                raise ValueError(
                    f"target={target.tolist()} is invalid at initialization: "
                    f"{problem[1]}"
                )
        if at_setpoint and np.array_equal(x0, self.model.initial_state):
            plan = self._default_plan
        else:
            plan = self._planner.plan(x0, target, *self._programs(context))
        memory = self.discrete_memory(discrete_state)
        memory.plan_states = plan.states.ravel()
        memory.plan_inputs = plan.inputs.ravel()
        memory.book = initial_book(self._planner, plan)[:]
        memory.target = target
        memory.request = memory.refused = 0.0
        return EventStatus.Succeeded()

    def calc_step(self, context, memory):
        return (*self._preview(memory), memory.book)

    def update_memory(self, context, step, memory):
        # ``memory`` holds the current memory until written.
        book = GovernorDiagnostics(memory.book.copy())
        book.step += 1
        if book.replan_switch:
            request = memory.request.copy()
            if self._delay:
                # A clone of a Context carries the request but not its job.
                self._start_replan(context, request)
        else:
            request = self._read_target(context, memory, book)
        if book.replan_switch and book.step >= book.replan_switch:
            self._switch(context, memory, book, request)
        memory.book = book[:]

    def _read_target(self, context, memory, book):
        """The re-plan request for the ``target`` on the port, or None when
        it is the plan's, refused before or refused now."""
        if not self._target_port.HasValue(context):
            # The memory's target throughout, which nothing refuses.
            return None
        target = self._target_port.Eval(context)
        if np.array_equal(target, memory.target):
            # A refused value that comes back later is a new refusal.
            memory.refused = 0.0
            book.refusal = 0
            return None
        refused = memory.refused
        if refused[0] and np.array_equal(target, refused[1:], equal_nan=True):
            book.refusal = refused[0]
            return None
        problem = self._planner.target_problem(target, self._checked_model(context))
        if problem is not None:
            # A NaN would reach the program's constraints, where Drake asserts
            # and ends the process; the others cannot be planned to.
            refuse(memory, book, problem[0], target)
            return None
        # The new plan starts from the reference point the MPC will track at
        # the switch, which the plan in force already fixes.
        book.replan_switch = book.step + self._delay
        start = self._preview(memory, book.replan_switch)[0][0]
        request = np.concatenate([start, target])
        memory.request = request
        book.refusal = 0
        if self._delay:
            self._start_replan(context, request)
        return request

    def _start_replan(self, context, request):
        self._dispatch.start(
            self._replan_job(context), request, lambda: self._programs(context)
        )

    def _switch(self, context, memory, book, request):
        """Follows the pending re-plan from this sample on, or refuses its
        target as unreachable when it found no trajectory."""

        def in_sample():
            return self._planner.replan(request, self._programs(context))

        if self._delay:
            # A re-plan whose worker process died is solved here: the same plan.
            plan, duration, waited = self._replan_job(context).result(in_sample)
            book.replan_overruns += duration > self._delay * self.model.time_step
            book.replan_wait_ms += 1e3 * waited
        else:
            plan, duration = in_sample()
        book.replan_ms_max = max(book.replan_ms_max, 1e3 * duration)
        book.replan_switch = 0
        target = request[self.model.num_states :]
        if plan is None:
            refuse(memory, book, "unreachable", target)
            return
        memory.plan_states = plan.states.ravel()
        memory.plan_inputs = plan.inputs.ravel()
        book.plan_start, book.plan_cost = book.step, plan.cost
        book.fallback_plans += self._planner.fell_back(plan)
        memory.target = target

    def preview(self, context):
        """(x^r_{t..t+N}, u^r_{t..t+N−1}) at the context's step t.

        Args:
            context: This system's Context.
        """
        return self._preview(self.memory(context))

    def _preview(self, memory, step=None):
        """The preview of the plan in ``memory`` at ``step`` (None: the
        memory's step t)."""
        book = GovernorDiagnostics(memory.book)
        step = book.step if step is None else step
        return reference_preview(
            held_plan(self.model, memory, book),
            int(round(step - book.plan_start)),
            self.preview_horizon,
        )
