"""Typed controller configuration, loaded with `pydrake.common.yaml.yaml_load_typed`.

The controller's sections are generic: ``ControllerConfig()`` builds for
any :class:`~drake_deepmpc.models.ControlAffineModel`, and its defaults are
for a robot at its own rate: the real-time QP (``mpc.solver: daqp``),
training rounds in a worker process, re-plans in a worker process where the
model pickles (else a thread), and, for the fields left ``None``, values
derived from the model when a controller is built
(:meth:`ControllerConfig.resolved`):

- Q and R by Bryson's rule: Q_ii = 1/r_i² with r_i half the width of X in
  coordinate i, R_ii = 1/s_i² with s_i half the width of U in input i, and
  Q_f = :data:`TERMINAL_WEIGHT_FACTOR`·Q;
- u^a_max = :data:`AUTHORITY_SHARE` × half the narrowest range of U;
- ``learning.transfer_delay`` = ``training_period`` (a round has until the
  next one starts), and ``learning.sgd_iterations`` as many as fit that
  window at :data:`SGD_ITERATIONS_PER_SECOND`, at most the paper's 200.

The learning defaults beyond the paper's are the fair study's picks
(``adaptation_rate`` 0.9, ``training_target: joint``, ``handover:
continuous``; docs/observer.md) and the ℓ1 projection, which lets u^a reach
u^a_max.

The paper's §6 values are pinned in ``configs/paper.yaml``. Each dataclass
checks itself (``validate``), naming the field and the allowed range. Paper
symbols map to fields:

==================  ==============================================
paper               field
==================  ==============================================
u^a_max             ``ControllerConfig.learning_authority``
N                   ``TrackingMpcConfig.horizon``
Q, R, Q_f           ``TrackingMpcConfig.{state,input,terminal}_weights``
N (eq. 8)           ``ReferenceGovernorConfig.horizon``
X_r, U_r factor     ``ReferenceGovernorConfig.tightening``
X_r's centre        ``ReferenceGovernorConfig.tightening_center``
θ (eq. 14)          ``LearningConfig.adaptation_rate``
p̄, ε                ``LearningConfig.buffer_capacity``, ``novelty_threshold``
z (selection)       ``LearningConfig.selection``
(beyond the paper)  ``LearningConfig.labels``, ``training_target``,
                    ``handover``
γ (observer)        ``ObserverConfig.gain``
(beyond the paper)  ``EstimatorConfig`` (R, Q of the EKF, d's σ)
==================  ==============================================

The observer and estimator sections are in
:mod:`drake_deepmpc.estimation_config` (``ObserverConfig`` and
``EstimatorConfig`` import from here too). The experiment's configuration
(the skid-steer robot, T, Algorithm 1's runs) is in
:mod:`drake_deepmpc.experiments.config`.
"""

import copy
import dataclasses
import math
import pickle
from dataclasses import dataclass, field

import numpy as np

from drake_deepmpc.estimation_config import EstimatorConfig, ObserverConfig
from drake_deepmpc.learning.adaptation import PROJECTIONS
from drake_deepmpc.learning.experience_selection import SELECTIONS
from drake_deepmpc.optimization import backends
from drake_deepmpc.optimization.backends import Ipopt, Snopt, SolverChoice, Sqp
from drake_deepmpc.validation import require, require_length, require_one_of

#: The shorthands of ``governor.solver``.
GOVERNOR_SOLVERS = ("sqp", "snopt", "ipopt")

_PLAN_QP_TOLERANCES = ("tol_gap_abs", "tol_gap_rel", "tol_feas", "tol_ktratio")
#: The governor's backends by shorthand.
GOVERNOR_SQP = Sqp(
    qp="clarabel",
    iterations=30,
    tolerance=1e-8,
    qp_options={name: 1e-10 for name in _PLAN_QP_TOLERANCES},
)
GOVERNOR_SNOPT = Snopt(
    {"Major iterations limit": 3000, "Major feasibility tolerance": 1e-9}
)
GOVERNOR_IPOPT = Ipopt({**Ipopt().options, "max_iter": 3000})

#: The values of ``learning.labels``.
LABELS = ("output", "disturbance")

#: The values of ``learning.training_target``.
TRAINING_TARGETS = ("features", "joint")

#: The values of ``learning.handover``.
HANDOVERS = ("switch", "continuous")

#: The values of ``learning.training_worker``.
TRAINING_WORKERS = ("thread", "process")

#: The values of ``governor.replan_worker`` (None: "process" where the model
#: pickles, else "thread").
REPLAN_WORKERS = ("thread", "process")

#: Q_f = TERMINAL_WEIGHT_FACTOR·Q where ``mpc.terminal_weights`` is None: a
#: terminal cost that holds x_N near x^r_N, as the paper's Q_f = 1e5·I does.
TERMINAL_WEIGHT_FACTOR = 1e4
#: u^a_max where ``learning_authority`` is None, as a share of half the
#: narrowest input range (Algorithm 1 gives 0.17–0.36 of it on the packaged
#: robots; docs/own_model.md).
AUTHORITY_SHARE = 0.3
#: The SGD iterations a second a round's budget assumes for
#: ``learning.sgd_iterations: None``: what the built-in MLP keeps in a worker
#: process below the loop's priority on a loaded machine (docs/learning.md).
SGD_ITERATIONS_PER_SECOND = 500
#: The paper's SGD iterations a round, the most the budget gives.
PAPER_SGD_ITERATIONS = 200

#: The values of ``governor.tightening_center``: the point c that X is shrunk
#: about, X_r = c + tightening·(X − c).
TIGHTENING_CENTERS = ("origin", "box_center", "setpoint")


def _require_at_least_one(section, prefix, names):
    for name in names:
        value = getattr(section, name)
        require(value >= 1, f"{prefix}.{name}", value, "an integer >= 1")


@dataclass
class TrackingMpcConfig:
    """The online tracking MPC, eqs. (9)–(13)."""

    horizon: int = 10  # N
    # The diagonals of Q, R and Q_f; None: Bryson's rule from X and U
    # (Q_f = TERMINAL_WEIGHT_FACTOR·Q), see resolved().
    state_weights: list[float] | None = None
    input_weights: list[float] | None = None
    terminal_weights: list[float] | None = None
    # The backend (drake_deepmpc.optimization.backends): !Sqp {qp: daqp}
    # (the exact-Hessian SQP, condensed QPs by DAQP), !Qp {solver: ...} (the
    # real-time iteration), !Snopt {options}, !Ipopt {options}, or a
    # shorthand: sqp, daqp (the default: one condensed QP a sample),
    # clarabel, osqp, snopt, ipopt.
    solver: SolverChoice = "daqp"

    def resolved(self, model):
        """A copy with the weights left None derived from ``model`` by
        Bryson's rule: 1/(half the width of X or U)² per coordinate.

        Args:
            model: The controller's model.
        """
        state, inputs = self.state_weights, self.input_weights
        terminal = self.terminal_weights
        if state is None:
            state = (4.0 / (model.state_upper - model.state_lower) ** 2).tolist()
        if inputs is None:
            inputs = (4.0 / (model.input_upper - model.input_lower) ** 2).tolist()
        if terminal is None:
            terminal = [TERMINAL_WEIGHT_FACTOR * w for w in state]
        return replace(
            self,
            state_weights=list(state),
            input_weights=list(inputs),
            terminal_weights=list(terminal),
        )

    def backend(self):
        """The backend ``solver`` names (:func:`backends.resolve`)."""
        return backends.resolve(self.solver, "mpc.solver")

    def validate(self, model):
        """ValueError naming the field unless this section fits ``model``.

        Args:
            model: The controller's model.

        Raises:
            ValueError: naming the first ``mpc.`` field out of its allowed range.
        """
        n, m = model.num_states, model.num_inputs
        _require_at_least_one(self, "mpc", ("horizon",))
        for name, size, sign, allowed in (
            ("state_weights", n, np.greater_equal, "entries >= 0 (Q ⪰ 0)"),
            ("input_weights", m, np.greater, "entries > 0 (R ≻ 0)"),
            ("terminal_weights", n, np.greater_equal, "entries >= 0 (Q ⪰ 0)"),
        ):
            weights = getattr(self, name)
            if weights is not None:
                require_length(f"mpc.{name}", weights, size)
                w = np.asarray(weights)
                require(np.all(sign(w, 0)), f"mpc.{name}", w.tolist(), allowed)
        self.backend()


@dataclass
class ReferenceGovernorConfig:
    """The offline reference governor, eq. (8) and Algorithm 2."""

    horizon: int = 100  # N_ref
    tightening: float = 0.9  # X_r = 0.9 X, U_r = 0.9 Ū
    # The centre c of X_r = c + tightening·(X − c): "origin" (the paper; X
    # must contain 0), "box_center" (the centre of X: any X) or "setpoint"
    # (x^s).
    tightening_center: str = "box_center"
    # The backend: the exact-Hessian SQP on whole QPs (X_r bounds every
    # state, which no condensed QP holds), several times faster than SNOPT
    # at N_ref = 100 (`make bench` section 8); !Snopt {options}, !Ipopt
    # {options}; or a shorthand: sqp, snopt, ipopt. An interior-point QP
    # stops about its default 1e-8 inside the active bounds, which costs a
    # plan ~1e-7 of eq. (8) (more than SNOPT's optimality tolerance on the
    # packaged pendulum and cart-pole); offline, the tighter QPs are cheap.
    solver: SolverChoice = field(default_factory=lambda: copy.deepcopy(GOVERNOR_SQP))
    # Plans where the SQP does not converge.
    fallback: Snopt | Ipopt = field(
        default_factory=lambda: copy.deepcopy(GOVERNOR_SNOPT)
    )
    # A re-plan to a new target runs in a worker thread and switches in this
    # many samples after the request, from the old plan's reference point at
    # that sample: a re-plan from rest on the skid-steer falls back to SNOPT,
    # which takes many samples' time (docs/benchmarks.md, "Figures behind
    # the code's choices") and inside one sample would stall it. 0: inside
    # the request's sample, switching at the next.
    replan_delay: int = 40  # [samples]
    # Where a background re-plan runs: "thread" (of the controller's process,
    # which SNOPT's solve holds the interpreter's lock from for tens of ms at
    # a time) or "process" (one spawned worker process for every governor:
    # no re-plan slows a sample; the model must pickle; a script then needs
    # the `if __name__ == "__main__":` guard). None: "process" where the
    # model pickles, else "thread" (chosen when the controller is built).
    # The same plans; no effect with replan_delay 0.
    replan_worker: str | None = None

    def backend(self):
        """The backend ``solver`` names, validated for eq. (8)."""
        choice = self.solver
        if isinstance(choice, str):
            require(
                choice in GOVERNOR_SOLVERS,
                "governor.solver",
                choice,
                f"one of {GOVERNOR_SOLVERS} or !Sqp, !Snopt, !Ipopt",
            )
            choice = {"sqp": GOVERNOR_SQP, "snopt": GOVERNOR_SNOPT}.get(
                choice, GOVERNOR_IPOPT
            )
        backend = backends.resolve(copy.deepcopy(choice), "governor.solver")
        require(
            not isinstance(backend, backends.Qp),
            "governor.solver",
            choice,
            "!Sqp, !Snopt or !Ipopt (a plan must converge: no real-time !Qp)",
        )
        if isinstance(backend, Sqp):
            require(
                backend.qp in backends.WHOLE_QP_SOLVERS,
                "governor.solver.qp",
                backend.qp,
                f"one of {backends.WHOLE_QP_SOLVERS} (X_r bounds every state, "
                "so no QP condenses)",
            )
            require(
                backend.tolerance > 0,
                "governor.solver.tolerance",
                backend.tolerance,
                "(0, inf) (the plan must converge)",
            )
        return backend

    def validate(self):
        """ValueError naming the field unless this section is usable."""
        _require_at_least_one(self, "governor", ("horizon",))
        require(
            0 < self.tightening <= 1, "governor.tightening", self.tightening, "(0, 1]"
        )
        require_one_of(
            "governor.tightening_center", self.tightening_center, TIGHTENING_CENTERS
        )
        self.backend()
        require(
            isinstance(self.replan_delay, int) and self.replan_delay >= 0,
            "governor.replan_delay",
            self.replan_delay,
            "an integer >= 0 (samples; 0: re-plan inside the sample)",
        )
        require(
            self.replan_worker is None or self.replan_worker in REPLAN_WORKERS,
            "governor.replan_worker",
            self.replan_worker,
            f"null (process where the model pickles) or one of {REPLAN_WORKERS}",
        )
        require(
            isinstance(self.fallback, (Snopt, Ipopt)),
            "governor.fallback",
            self.fallback,
            "!Snopt or !Ipopt",
        )


@dataclass
class LearningConfig:
    """The network in the loop: Algorithms 3 and 4, eqs. (14)–(16)."""

    enabled: bool = True
    # θ of eq. (14); the paper's is 0.5, the fair study's pick 0.9
    # (docs/observer.md).
    adaptation_rate: float = 0.9
    # The built-in MLP's hidden layers: ReLU, …, then n_2 tanh units.
    hidden_sizes: list[int] = field(default_factory=lambda: [8, 12, 4])
    # A torch network in place of the built-in MLP: "package.module:factory",
    # factory(num_states) -> torch.nn.Module, called with torch seeded by
    # `seed` (docs/own_network.md). Python code may instead pass the module
    # itself: build_deep_mpc_controller(..., network=module).
    network: str = ""
    # The torch.optim optimizer a torch network trains with, by class name,
    # at sgd_learning_rate, with these keyword options. "SGD" without
    # options is the paper's plain step, the only one the built-in MLP has.
    optimizer: str = "SGD"
    optimizer_options: dict[str, float] = field(default_factory=dict)
    training_period: int = 20  # T_{k+1} − T_k [steps]
    # t_j − T_k [steps], a round's window; None: training_period (a round
    # has until the next one starts). The paper's is 1.
    transfer_delay: int | None = None
    sgd_learning_rate: float = 0.01
    # SGD iterations a round; None: what fits the window transfer_delay·Ts
    # at SGD_ITERATIONS_PER_SECOND, at most the paper's 200.
    sgd_iterations: int | None = None
    batch_size: int = 16
    buffer_capacity: int = 40  # p̄
    novelty_threshold: float = 1e-3  # ε
    # Train in a worker thread between T_k and t_j (the paper's "remote
    # training thread"); the results are the same as training in the sample.
    background_training: bool = True
    # Where a background round runs: "thread" (of the controller's process,
    # the paper's) or "process" (one worker process below the loop's OS
    # priority, spawned once: no round shares the interpreter, so a training
    # round never slows a sample; a script then needs the
    # `if __name__ == "__main__":` guard; a network of your own must pickle).
    # The same results; no effect without background_training.
    training_worker: str = "process"
    # A trained parameter larger than this (or not finite) rejects the round.
    max_parameter_magnitude: float = 1e3
    seed: int = 0
    # The output layer's bounded set: "paper" (eq. 15/16, the ℓ2 ball of
    # radius W̄, which lets u^a reach about half of u^a_max) or "l1"
    # (||k_i||_1 <= u^a_max: ||u^a||_inf <= u^a_max, reached).
    projection: str = "l1"
    # What the replay buffer labels x with: "output" (the paper: the main
    # network's output −u^a_t at x_t) or "disturbance" (ĥ(x_{t−1}) = ũ_{t−1}
    # − u^a_{t−1}, the disturbance the update law measured at x_{t−1}).
    labels: str = "output"
    # The replay buffer's data-matrix column z: "state" (z = x_t) or
    # "features" (z = φ_j(x_t) under the hidden layers in the loop, the
    # regressor the output layer adapts on); the buffer stores x either way.
    selection: str = "state"
    # What a training round fits: "features" (the paper: the hidden layers,
    # with the output layer frozen at K_{T_k}) or "joint" (the hidden layers
    # and K together, K starting at K_{T_k} and projected onto the output
    # layer's set after every SGD step; at t_j the main loop takes both; the
    # fair study's pick).
    training_target: str = "joint"
    # What happens to K at t_j: "switch" (the paper: K_t is kept, only φ_j
    # changes) or "continuous" (K_t then takes one step of eq. (14) with
    # θ = 1 on φ_{j+1}(x_t) toward the old output K_tᵀ φ_j(x_t), projected:
    # u^a_t does not jump at the hand-over, unless the projection binds; the
    # fair study's pick).
    handover: str = "continuous"

    def resolved(self, time_step):
        """A copy with ``transfer_delay`` and ``sgd_iterations`` left None
        chosen for the sample time ``time_step`` (see the fields).

        Args:
            time_step: Ts [s].
        """
        delay = self.transfer_delay
        if delay is None:
            delay = self.training_period
        iterations = self.sgd_iterations
        if iterations is None:
            budget = math.floor(SGD_ITERATIONS_PER_SECOND * delay * time_step)
            iterations = min(PAPER_SGD_ITERATIONS, max(1, budget))
        return replace(self, transfer_delay=delay, sgd_iterations=iterations)

    def validate(self):
        """ValueError naming the field unless this section is usable."""
        require(
            0 < self.adaptation_rate < 1,
            "learning.adaptation_rate",
            self.adaptation_rate,
            "(0, 1)",
        )
        sizes = self.hidden_sizes
        require(
            isinstance(sizes, (list, tuple))
            and len(sizes) >= 1
            and all(isinstance(s, int) and s >= 1 for s in sizes),
            "learning.hidden_sizes",
            sizes,
            "a non-empty list of positive layer sizes (a network of your own: "
            "learning.network, or build_deep_mpc_controller(..., network=module))",
        )
        require(
            isinstance(self.network, str),
            "learning.network",
            self.network,
            "'' or 'package.module:factory' (a module object goes to "
            "build_deep_mpc_controller(..., network=module))",
        )
        _require_at_least_one(
            self, "learning", ("training_period", "batch_size", "buffer_capacity")
        )
        require(
            self.sgd_iterations is None or self.sgd_iterations >= 1,
            "learning.sgd_iterations",
            self.sgd_iterations,
            "null (what fits the window) or an integer >= 1",
        )
        # t_j > T_k keeps the trainer's unrestricted update at T_k (which Drake
        # runs before the discrete updates of that sample) from changing what
        # the main loop sees at T_k.
        require(
            self.transfer_delay is None
            or 1 <= self.transfer_delay <= self.training_period,
            "learning.transfer_delay",
            self.transfer_delay,
            f"[1, training_period={self.training_period}]",
        )
        for name in ("sgd_learning_rate", "max_parameter_magnitude"):
            value = getattr(self, name)
            require(value > 0, f"learning.{name}", value, "(0, inf)")
        require(
            self.novelty_threshold >= 0,
            "learning.novelty_threshold",
            self.novelty_threshold,
            "[0, inf)",
        )
        for name, choices in (
            ("labels", LABELS),
            ("projection", PROJECTIONS),
            ("selection", SELECTIONS),
            ("training_target", TRAINING_TARGETS),
            ("handover", HANDOVERS),
            ("training_worker", TRAINING_WORKERS),
        ):
            require_one_of(f"learning.{name}", getattr(self, name), choices)


@dataclass
class ControllerConfig:
    """Everything a Deep MPC (or tube MPC) controller needs."""

    # u^a_max; None: AUTHORITY_SHARE × half the narrowest input range.
    learning_authority: float | None = None
    mpc: TrackingMpcConfig = field(default_factory=TrackingMpcConfig)
    governor: ReferenceGovernorConfig = field(default_factory=ReferenceGovernorConfig)
    learning: LearningConfig = field(default_factory=LearningConfig)
    observer: ObserverConfig = field(default_factory=ObserverConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)

    def resolved(self, model) -> "ControllerConfig":
        """A validated copy with every field left None chosen for ``model``
        (the module's docstring says how) and each ``solver`` its backend;
        the controllers build from it.

        Args:
            model: The controller's model.

        Raises:
            ValueError: naming the field, unless the config fits ``model``.
        """
        self.validate(model)
        resolved = replace(
            self,
            mpc=self.mpc.resolved(model),
            learning=self.learning.resolved(model.time_step),
        )
        if resolved.learning_authority is None:
            resolved.learning_authority = AUTHORITY_SHARE * model.input_half_width
        if resolved.governor.replan_worker is None:
            worker = "process" if _pickles(model) else "thread"
            resolved.governor.replan_worker = worker
        # The solver choices resolved once: each section holds its backend.
        resolved.mpc.solver = resolved.mpc.backend()
        resolved.governor.solver = resolved.governor.backend()
        resolved.validate(model)
        return resolved

    def validate(self, model):
        """ValueError naming the field unless this config fits ``model``
        (fields left None are chosen by :meth:`resolved`).

        Args:
            model: The controller's model.

        Raises:
            ValueError: naming the first field out of its allowed range.
        """
        ua = self.learning_authority
        # Ū = [input_lower + u^a_max, input_upper − u^a_max] must not be empty:
        # 2·u^a_max < min(input_upper − input_lower).
        limit = model.input_half_width
        require(
            ua is None or 0 <= ua < limit,
            "learning_authority",
            ua,
            f"[0, {limit:g}): below half the narrowest input range, "
            "min(input_upper − input_lower)/2 (u_max for U = [−u_max, u_max])",
        )
        self.mpc.validate(model)
        self.governor.validate()
        self.learning.validate()
        self.observer.validate()
        self.estimator.validate(model)


def _pickles(model):
    """Whether ``model`` reaches a worker process: it pickles, and its class
    is not defined in ``__main__`` (a script's or a notebook's, which a
    spawned process does not have)."""
    if type(model).__module__ == "__main__":
        return False
    try:
        pickle.dumps(model)
    except Exception:  # pickle raises TypeError, PicklingError, RuntimeError …
        return False
    return True


def replace(config, **changes):
    """A deep copy of a config dataclass with some fields changed.

    Args:
        config: A config dataclass.
        **changes: The fields to change and their new values.
    """
    return dataclasses.replace(copy.deepcopy(config), **changes)
