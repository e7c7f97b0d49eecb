"""Typed configuration, loaded with `pydrake.common.yaml.yaml_load_typed`.

Every number of the paper's §6 experiment is a default here and is spelled
out in the packaged ``configs/paper.yaml``. Paper symbols map to fields:

=================  ==============================================
paper              field
=================  ==============================================
u_max              ``SkidSteerConfig.force_max`` (model.u_max)
u^a_max            ``ControllerConfig.learning_authority``
N                  ``TrackingMpcConfig.horizon``
Q, R, Q_f          ``TrackingMpcConfig.{state,input,terminal}_weights``
N (eq. 8)          ``ReferenceGovernorConfig.horizon``
X_r, U_r factor    ``ReferenceGovernorConfig.tightening``
T                  ``ExperimentConfig.steps``
=================  ==============================================
"""

import copy
import dataclasses
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_load_typed

from drake_deepmpc.trajectory_program import NLP_SOLVERS, QP_SOLVERS


@dataclass
class SkidSteerConfig:
    """The robot of §6 (eq. 18)."""

    mass: float = 15.0
    inertia: float = 0.1
    wheel_distance: float = 0.1
    reference_speed: float = 0.8
    time_step: float = 0.05
    force_max: float = 10.0
    state_lower: list[float] = field(
        default_factory=lambda: [-2.0, -0.5, -math.pi / 2, -1.5, -3.0]
    )
    state_upper: list[float] = field(
        default_factory=lambda: [1.0, 0.5, math.pi / 2, 1.5, 3.0]
    )
    initial_state: list[float] = field(
        default_factory=lambda: [-1.0, -0.25, math.pi / 4, 0.0, -math.pi / 8]
    )


@dataclass
class TrackingMpcConfig:
    """The online tracking MPC, eqs. (9)–(13)."""

    horizon: int = 10
    state_weights: list[float] = field(default_factory=lambda: [0.5, 2, 1, 0.5, 5])
    input_weights: list[float] = field(default_factory=lambda: [1.0, 1.0])
    terminal_weights: list[float] = field(default_factory=lambda: [1e5] * 5)
    solver: str = "snopt"  # NLP: snopt, ipopt; real-time QP: osqp, clarabel
    max_iterations: int = 500  # NLP solver iterations
    qp_max_iterations: int = 10000  # QP solver iterations (real-time mode)
    sqp_iterations: int = 1  # most QPs per sample in the real-time mode
    sqp_tolerance: float = 0.0  # stop once a step is this small (0: always k QPs)


@dataclass
class ReferenceGovernorConfig:
    """The offline reference governor, eq. (8) and Algorithm 2."""

    horizon: int = 100
    tightening: float = 0.9
    solver: str = "snopt"
    max_iterations: int = 3000


@dataclass
class LearningConfig:
    """The network in the loop: Algorithms 3 and 4, eqs. (14)–(16)."""

    enabled: bool = True
    adaptation_rate: float = 0.5  # θ of eq. (14)
    hidden_sizes: list[int] = field(default_factory=lambda: [8, 12, 4])
    training_period: int = 20  # T_{k+1} − T_k [steps]
    transfer_delay: int = 1  # t_j − T_k [steps]
    sgd_learning_rate: float = 0.01
    sgd_iterations: int = 200
    batch_size: int = 16
    buffer_capacity: int = 40  # p̄
    novelty_threshold: float = 1e-3  # ε
    background_training: bool = False
    # A trained parameter larger than this (or not finite) rejects the round.
    max_parameter_magnitude: float = 1e3
    seed: int = 0


@dataclass
class ControllerConfig:
    """Everything a Deep MPC (or tube MPC) controller needs."""

    learning_authority: float = 0.6
    mpc: TrackingMpcConfig = field(default_factory=TrackingMpcConfig)
    governor: ReferenceGovernorConfig = field(default_factory=ReferenceGovernorConfig)
    learning: LearningConfig = field(default_factory=LearningConfig)


@dataclass
class AuthorityEstimationConfig:
    """``--ua-max auto``: Algorithm 1 on M tube-MPC runs of the true plant."""

    trajectories: int = 4  # M
    steps: int = 100
    # Initial states x_0 + U(−spread, spread), kept inside X_r.
    initial_state_spread: list[float] = field(
        default_factory=lambda: [0.1, 0.05, 0.1, 0.1, 0.2]
    )
    margin: float = 1.0
    seed: int = 0


@dataclass
class ExperimentConfig:
    """The paper's numerical experiment (§6)."""

    steps: int = 100
    model: SkidSteerConfig = field(default_factory=SkidSteerConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    authority_estimation: AuthorityEstimationConfig = field(
        default_factory=AuthorityEstimationConfig
    )


PAPER_CONFIG = "paper.yaml"


def load_config(path: str | Path | None = None) -> ExperimentConfig:
    """Loads an :class:`ExperimentConfig` from YAML (the packaged paper one if
    ``path`` is None) and validates it.

    Raises:
        ValueError: for a missing file, bad YAML, an unknown key (Drake's
            typed loader refuses it) or an invalid value.
    """
    if path is None:
        text = resources.files("drake_deepmpc.configs").joinpath(PAPER_CONFIG)
        config = yaml_load_typed(schema=ExperimentConfig, data=text.read_text())
    else:
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"config file {str(path)!r} does not exist")
        try:
            config = yaml_load_typed(schema=ExperimentConfig, filename=str(path))
        except Exception as error:  # yaml's and Drake's schema errors alike
            message = " ".join(str(error).split())
            raise ValueError(f"config file {str(path)!r}: {message}") from error
    validate_experiment_config(config)
    return config


def replace(config, **changes):
    """A deep copy of a config dataclass with some fields changed."""
    return dataclasses.replace(copy.deepcopy(config), **changes)


def validate_experiment_config(config: ExperimentConfig):
    """ValueError naming the field unless ``config`` is usable."""
    _require(config.steps > 0, "steps", config.steps, "an integer >= 1")
    model = config.model
    for name in ("mass", "inertia", "wheel_distance", "time_step", "force_max"):
        value = getattr(model, name)
        _require(value > 0, f"model.{name}", value, "(0, inf)")
    for name in ("state_lower", "state_upper", "initial_state"):
        _require_length(f"model.{name}", getattr(model, name), 5)
    validate_authority_estimation(config.authority_estimation)


def validate_controller_config(config: ControllerConfig, model):
    """Checks a controller config against the model it will control."""
    n, m = model.num_states, model.num_inputs
    ua = config.learning_authority
    _require(
        0 <= ua < model.u_max, "learning_authority", ua, f"[0, u_max={model.u_max})"
    )
    mpc = config.mpc
    _require(mpc.horizon >= 1, "mpc.horizon", mpc.horizon, "an integer >= 1")
    _require_length("mpc.state_weights", mpc.state_weights, n)
    _require_length("mpc.input_weights", mpc.input_weights, m)
    _require_length("mpc.terminal_weights", mpc.terminal_weights, n)
    for name in ("state_weights", "terminal_weights"):
        w = np.asarray(getattr(mpc, name))
        _require(np.all(w >= 0), f"mpc.{name}", w.tolist(), "entries >= 0 (Q ⪰ 0)")
    w = np.asarray(mpc.input_weights)
    _require(np.all(w > 0), "mpc.input_weights", w.tolist(), "entries > 0 (R ≻ 0)")
    _require(
        mpc.solver in NLP_SOLVERS + QP_SOLVERS,
        "mpc.solver",
        mpc.solver,
        f"one of {NLP_SOLVERS + QP_SOLVERS}",
    )
    for name in ("qp_max_iterations", "sqp_iterations"):
        value = getattr(mpc, name)
        _require(value >= 1, f"mpc.{name}", value, "an integer >= 1")
    _require(mpc.sqp_tolerance >= 0, "mpc.sqp_tolerance", mpc.sqp_tolerance, "[0, inf)")
    _require(
        config.governor.solver in NLP_SOLVERS,
        "governor.solver",
        config.governor.solver,
        f"one of {NLP_SOLVERS}",
    )
    for section in (mpc, config.governor):
        prefix = "mpc" if section is mpc else "governor"
        _require(
            section.max_iterations >= 1,
            f"{prefix}.max_iterations",
            section.max_iterations,
            "an integer >= 1",
        )
    _validate_learning(config.learning)
    gov = config.governor
    _require(gov.horizon >= 1, "governor.horizon", gov.horizon, "an integer >= 1")
    _require(0 < gov.tightening <= 1, "governor.tightening", gov.tightening, "(0, 1]")


def _validate_learning(learning: LearningConfig):
    _require(
        0 < learning.adaptation_rate < 1,
        "learning.adaptation_rate",
        learning.adaptation_rate,
        "(0, 1)",
    )
    _require(
        len(learning.hidden_sizes) >= 1 and min(learning.hidden_sizes) >= 1,
        "learning.hidden_sizes",
        list(learning.hidden_sizes),
        "a non-empty list of positive layer sizes",
    )
    for name in ("training_period", "sgd_iterations", "batch_size", "buffer_capacity"):
        value = getattr(learning, name)
        _require(value >= 1, f"learning.{name}", value, "an integer >= 1")
    # t_j > T_k is what keeps the trainer's unrestricted update at T_k (which
    # Drake runs before the discrete updates of that sample) from changing
    # what the main loop sees at T_k.
    _require(
        1 <= learning.transfer_delay <= learning.training_period,
        "learning.transfer_delay",
        learning.transfer_delay,
        f"[1, training_period={learning.training_period}]",
    )
    _require(
        learning.sgd_learning_rate > 0,
        "learning.sgd_learning_rate",
        learning.sgd_learning_rate,
        "(0, inf)",
    )
    _require(
        learning.max_parameter_magnitude > 0,
        "learning.max_parameter_magnitude",
        learning.max_parameter_magnitude,
        "(0, inf)",
    )
    _require(
        learning.novelty_threshold >= 0,
        "learning.novelty_threshold",
        learning.novelty_threshold,
        "[0, inf)",
    )


def validate_authority_estimation(config: AuthorityEstimationConfig):
    """ValueError naming the field unless ``config`` is usable."""
    _require(
        config.trajectories >= 1,
        "authority_estimation.trajectories",
        config.trajectories,
        "an integer >= 1",
    )
    _require(
        config.steps >= 1, "authority_estimation.steps", config.steps, "an integer >= 1"
    )
    _require(
        config.margin >= 1, "authority_estimation.margin", config.margin, "[1, inf)"
    )
    _require_length(
        "authority_estimation.initial_state_spread", config.initial_state_spread, 5
    )


def _require(ok, name, value, allowed):
    if not ok:
        raise ValueError(f"{name}={value!r} is invalid; allowed: {allowed}")


def _require_length(name, value, length):
    _require(len(value) == length, name, list(value), f"a list of {length} numbers")


def make_skid_steer(config: SkidSteerConfig):
    """The :class:`SkidSteerRobot` a :class:`SkidSteerConfig` describes."""
    from drake_deepmpc.models.skid_steer import SkidSteerRobot

    # The config's fields are the robot's keyword arguments, one for one.
    return SkidSteerRobot(**dataclasses.asdict(config))
