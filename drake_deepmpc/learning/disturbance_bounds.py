"""Algorithm 1: the disturbance bound w_max and the learning authority u^a_max
from recorded trajectories."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from pydrake.systems.primitives import VectorLog

#: Above this RMS share of the model error outside range(g), Algorithm 1
#: warns. Below a fifth, cancelling the matched part leaves at most a fifth of
#: ||w|| (RMS), small next to what learning removes; above it, the floor left
#: is enough to keep Deep MPC visibly off target. Explicit Euler's own
#: position error gives the packaged Drake scenarios about 5 %, well below.
UNMATCHED_SHARE_WARNING = 0.2

#: A transition whose box-scaled ||w|| is at most this is rounding (f̄
#: reproduces the plant), and the direction of rounding says nothing about
#: the model.
NEGLIGIBLE_ERROR = 1e-9

#: ... nor does one whose ||w|| is below this share of the RMS ||w||: near an
#: equilibrium f̄ may be nearly exact, and the ratio of two tiny vectors there
#: would set the maximum share. Relative to the RMS, not the largest ||w||,
#: so that one outlier does not drop every other transition.
NEGLIGIBLE_SHARE_OF_RMS = 0.01


def estimate_disturbance_bounds(trajectories, model):
    """Algorithm 1 of the paper.

    For every recorded step, w = x_{j+1} − f(x_j) − g(x_j) u_j (the part of the
    transition the nominal model does not explain, g(x_j) h(x_j) on eq. (1))
    and w^a = g(x_j)^† w (the matched input that would cancel it).

    Norms: w_max is the largest Euclidean norm ||w||_2, the bound of
    assumption (1-b); u^a_max is the largest ||w^a||_inf, because the learning
    authority bounds ||u^a||_inf, like U bounds ||u||_inf.

    Args:
        trajectories: One trajectory or a list of them, each one of

            - a record with ``states`` and ``inputs`` arrays, such as a
              :class:`~drake_deepmpc.closed_loop.SimulationLog`;
            - a (states, inputs) pair of arrays whose rows are samples: states
              (T+1, n) and inputs (T, m), or T of each, as two
              ``LogVectorOutput`` logs sampled at the same times give. Then
              the last input is dropped: its successor state x_T was not
              logged, so only the transitions j = 0..T−2 are known;
            - a (states, inputs) pair of Drake ``VectorLog`` (``data()`` is
              (size, T), one column a sample), with the same counts.

            The inputs are u in the MODEL's units, the u of eq. (1) that g
            multiplies, inside U = [input_lower, input_upper]. A model with an
            ``actuation_scale`` S ≠ 1 (a ``MultibodyPlantModel`` whose
            actuators' effort limits differ) has u = S⁻¹τ: the controller's
            ``control`` port outputs τ = S u in N or N·m, so a log of that
            port is converted first, ``model.from_actuation(tau)`` (rows of
            τ). A :func:`~drake_deepmpc.closed_loop.simulate` log already
            holds u: the closed loop converts the ``control`` it logs.
        model: The :class:`ControlAffineModel` (f, g).

    Returns:
        (w_max, u^a_max) as floats.

    Raises:
        ValueError: when a trajectory's arrays have the wrong number of
            columns or inconsistent sample counts, or when its inputs leave
            U by more than rounding (they then look like τ in the
            actuators' units, see above).
    """
    if _is_trajectory(trajectories):
        trajectories = [trajectories]
    w_max, ua_max = 0.0, 0.0
    for index, trajectory in enumerate(trajectories):
        states, inputs = _transitions(index, trajectory, model)
        for x, u, x_next in zip(states[:-1], inputs, states[1:]):
            w = x_next - model.f(x) - model.g(x) @ u
            wa = model.g_pinv(x) @ w
            w_max = max(w_max, float(np.linalg.norm(w)))
            ua_max = max(ua_max, float(np.max(np.abs(wa))))
    return w_max, ua_max


class UnmatchedUncertaintyWarning(UserWarning):
    """The model error has a large part outside range(g(x)), which eq. (1)
    assumes away and no learning control u^a can cancel."""


@dataclass(frozen=True)
class DisturbanceReport:
    """Algorithm 1 and how much of the model error is unmatched.

    The unmatched part of w is what is left of it after the best matched
    correction, min over a of ||w − g(x) a||. Measured in the Euclidean norm
    of raw states it would depend on their units (metres or millimetres, rad
    or deg), so it is measured in states scaled by the box widths of X,
    x̃_i = x_i / (upper_i − lower_i): the range X the model is asked to cover
    sets what counts as a large error in each coordinate, and a change of
    units changes X alike, so the shares do not change. The projector is the
    orthogonal one onto range(D g) in these coordinates (D = diag(1/width)),
    so a share lies in [0, 1]; with equal widths it is (I − g g^†) w with the
    model's Euclidean g^†, and for a g whose columns lie along state axes
    (g = Ts·[0; M⁻¹] of a mechanical model, say) the two agree for any box.
    """

    w_max: float  # largest ||w||_2, as estimate_disturbance_bounds
    ua_max: float  # largest ||g^† w||_inf, as estimate_disturbance_bounds
    #: sqrt(Σ ||w̃_⊥||² / Σ ||w̃||²) over the counted transitions.
    unmatched_share: float
    #: The largest ||w̃_⊥|| / ||w̃|| of one counted transition.
    unmatched_share_max: float
    #: Transitions counted: ||w̃|| above NEGLIGIBLE_ERROR and
    #: NEGLIGIBLE_SHARE_OF_RMS of the RMS (none: both shares 0).
    transitions: int

    @property
    def unmatched(self) -> bool:
        """The unmatched share is above :data:`UNMATCHED_SHARE_WARNING`."""
        return self.unmatched_share > UNMATCHED_SHARE_WARNING

    def share_text(self) -> str:
        """The unmatched share in words, for a printed report."""
        return (
            f"unmatched share of w = {100 * self.unmatched_share:.1f} % (RMS over "
            f"{self.transitions} transitions, states scaled by X; at most "
            f"{100 * self.unmatched_share_max:.1f} % in one)"
        )

    def warning(self) -> str | None:
        """What to do about a large unmatched share, or None."""
        if not self.unmatched:
            return None
        return (
            f"{100 * self.unmatched_share:.0f} % of the model error w = x_{{t+1}} "
            "− f(x_t) − g(x_t) u_t lies outside the range of g(x_t) (RMS over "
            f"{self.transitions} transitions, states scaled by X). This part "
            "is unmatched uncertainty, which eq. (1) assumes away and no "
            "learning control u^a can cancel, so Deep MPC keeps the tracking "
            "error it causes. Improve the model's f and g (its dynamics, parameters, "
            "discretization), or accept that tracking floor."
        )


def disturbance_report(trajectories, model, *, warn=True) -> DisturbanceReport:
    """Algorithm 1 (:func:`estimate_disturbance_bounds`) and the unmatched
    share of the model error w on the same data (see
    :class:`DisturbanceReport`).

    Args:
        trajectories: As for :func:`estimate_disturbance_bounds`.
        model: The :class:`ControlAffineModel` (f, g).
        warn: Issue an :class:`UnmatchedUncertaintyWarning` when the
            unmatched share is above :data:`UNMATCHED_SHARE_WARNING`; a
            caller that reports the share itself turns this off.
    """
    trajectories = (
        [trajectories] if _is_trajectory(trajectories) else list(trajectories)
    )
    w_max, ua_max = estimate_disturbance_bounds(trajectories, model)
    widths = model.state_upper - model.state_lower
    errors, unmatched = [], []
    for index, trajectory in enumerate(trajectories):
        states, inputs = _transitions(index, trajectory, model)
        for x, u, x_next in zip(states[:-1], inputs, states[1:]):
            g = np.asarray(model.g(x), float)
            w = (x_next - model.f(x) - g @ u) / widths
            basis, _ = np.linalg.qr(g / widths[:, None])  # of range(D g)
            errors.append(np.linalg.norm(w))
            unmatched.append(np.linalg.norm(w - basis @ (basis.T @ w)))
    errors, unmatched = np.array(errors), np.array(unmatched)
    rms = np.sqrt(np.mean(errors**2)) if errors.size else 0.0
    counted = errors > max(NEGLIGIBLE_ERROR, NEGLIGIBLE_SHARE_OF_RMS * rms)
    share, share_max = 0.0, 0.0
    if np.any(counted):
        errors, unmatched = errors[counted], unmatched[counted]
        share = float(np.sqrt(np.sum(unmatched**2) / np.sum(errors**2)))
        share_max = float(np.max(unmatched / errors))
    report = DisturbanceReport(
        w_max, ua_max, share, share_max, int(np.count_nonzero(counted))
    )
    if warn and report.unmatched:
        warnings.warn(report.warning(), UnmatchedUncertaintyWarning, stacklevel=2)
    return report


def _is_record(item):
    """Whether ``item`` carries its trajectory as ``states`` and ``inputs``."""
    return hasattr(item, "states") and hasattr(item, "inputs")


def _is_trajectory(item):
    """Whether ``item`` is one trajectory (a record or a pair of arrays or
    logs), not a list of them."""
    if _is_record(item):
        return True
    return (
        isinstance(item, tuple)
        and len(item) == 2
        and all(isinstance(a, (np.ndarray, VectorLog)) for a in item)
    )


def _transitions(index, trajectory, model):
    """States (K+1, n) and inputs (K, m) of the K transitions ``trajectory``
    records."""
    if _is_record(trajectory):
        trajectory = (trajectory.states, trajectory.inputs)
    states, inputs = (
        item.data().T if isinstance(item, VectorLog) else np.asarray(item, float)
        for item in trajectory
    )
    n, m = model.num_states, model.num_inputs
    for name, array, width in (("states", states, n), ("inputs", inputs, m)):
        if array.ndim != 2 or array.shape[1] != width:
            raise ValueError(
                f"trajectory {index}: {name} have shape {array.shape}; expected "
                f"(samples, {width}), one row a sample"
            )
    if states.shape[0] == inputs.shape[0] >= 1:
        inputs = inputs[:-1]
    if states.shape[0] != inputs.shape[0] + 1:
        raise ValueError(
            f"trajectory {index} has {states.shape[0]} states and "
            f"{inputs.shape[0]} inputs; allowed: one more state than inputs "
            "(x_0..x_T with u_0..u_{T−1}) or as many, at least one (the last "
            "input is dropped)"
        )
    _check_model_units(index, inputs, model)
    return states, inputs


#: The excess over U that rounding explains, a fraction of u_max: the
#: controllers clip u^m into U − u^a exactly, so u = u^m + u^a leaves U by one
#: rounding.
_ROUNDING = 1e-9


def _check_model_units(index, inputs, model):
    """ValueError if ``inputs`` leave U = [input_lower, input_upper] by more
    than rounding: what a log of τ = S u (the controller's ``control`` port,
    in the actuators' units) instead of u looks like when S ≠ 1."""
    if not inputs.size:
        return
    excess = _excess(inputs, model)
    sample, component = np.unravel_index(np.argmax(excess), excess.shape)
    if excess[sample, component] > _ROUNDING * model.u_max:
        hint = (
            "they look like the actuators' units (τ = S u, the controller's "
            "control port): pass model.from_actuation(tau), which lies in U"
            if np.max(_excess(model.from_actuation(inputs), model))
            <= _ROUNDING * model.u_max
            else "inputs in the actuators' units (τ = S u, the controller's "
            "control port) are converted by model.from_actuation(tau), but "
            "these leave U in either units"
        )
        raise ValueError(
            f"trajectory {index}: inputs[{sample}][{component}] = "
            f"{inputs[sample, component]:.6g} is outside U's "
            f"[{model.input_lower[component]:.6g}, "
            f"{model.input_upper[component]:.6g}]; allowed: u in the model's "
            f"units, within U; {hint}"
        )


def _excess(inputs, model):
    """How far each input lies outside U, per component (0 inside)."""
    return np.maximum(
        np.maximum(model.input_lower - inputs, inputs - model.input_upper), 0.0
    )
