"""The reference governor's sets: Ū, X_r and U_r (§4's tightening) and the
checks of a set-point x^s against them."""

from __future__ import annotations

import numpy as np

from drake_deepmpc.numerics import all_finite
from drake_deepmpc.validation import box_text

#: As the model's check of (x^s, u^s): the largest ``|x^s − f̄(x^s, u^s)|``
#: of a set-point the governor accepts.
EQUILIBRIUM_TOLERANCE = 1e-8

#: Why a target is refused (:func:`setpoint_problem` finds all but
#: "unreachable", which only a solve of eq. (8) finds).
REFUSAL_REASONS = ("nonfinite", "outside", "not_equilibrium", "unreachable")


def reduced_input_bounds(model, learning_authority):
    """Ū = [input_lower + u^a_max, input_upper − u^a_max] per component: what
    the MPC keeps of U for u_{t+i|t}, i ≥ 1 (eq. 12), whatever u^a ∈
    [−u^a_max, u^a_max] is added to it. Returns (lower, upper).

    Args:
        model: The controller's model.
        learning_authority: u^a_max.
    """
    return (
        model.input_lower + learning_authority,
        model.input_upper - learning_authority,
    )


def tightened_sets(model, config):
    """(x_lower, x_upper, (u_lower, u_upper)) of X_r and U_r (§4 heuristic).

    X_r = c + tightening·(X − c) shrinks the box X about the centre c of
    ``governor.tightening_center``: the origin (the paper's X_r = 0.9 X), the
    centre of X or the set-point x^s. U_r = c_u + tightening·(Ū − c_u)
    shrinks Ū = [input_lower + u^a_max, input_upper − u^a_max] by the same
    factor about its own centre c_u, per component: for the paper's
    symmetric U that centre is 0, so U_r = tightening·Ū.

    Args:
        model: The :class:`ControlAffineModel` (its X, U and x^s).
        config: A :class:`ControllerConfig` (its ``governor`` section and
            ``learning_authority``).

    Raises:
        ValueError: if the ``governor`` section is invalid.
    """
    gov = config.governor
    gov.validate()

    def shrunk(lo, hi, c):
        return c + gov.tightening * (lo - c), c + gov.tightening * (hi - c)

    lower, upper = model.state_lower, model.state_upper
    center = {
        "origin": np.zeros_like(lower),
        "box_center": (lower + upper) / 2,
        "setpoint": model.state_setpoint,
    }[gov.tightening_center]
    # About Ū's centre, not the origin or u^s: a one-sided Ū (a thrust in
    # [0, u_upper]) need not contain the origin, and scaling about u^s would
    # move the symmetric paper box's U_r wherever u^s ≠ 0; the centre keeps
    # every component's margin a fixed share of its range.
    u_lower, u_upper = reduced_input_bounds(model, config.learning_authority)
    u_r = shrunk(u_lower, u_upper, (u_lower + u_upper) / 2)
    return (*shrunk(lower, upper, center), u_r)


def check_tightened_sets(model, config):
    """ValueError unless the tightening shrinks X (about the origin, X must
    contain it) and the set-point lies in X_r (its input: setpoint_problem).

    Args:
        model: The controller's model.
        config: The :class:`~drake_deepmpc.config.ControllerConfig`.

    Raises:
        ValueError: naming ``governor.tightening_center`` when X does not
            contain the origin it scales about, or ``state_setpoint`` when it
            lies outside X_r.
    """
    outside = np.any(model.state_lower > 0) or np.any(model.state_upper < 0)
    if config.governor.tightening_center == "origin" and outside:
        raise ValueError(
            "governor.tightening_center='origin' scales the box X about the "
            f"origin, so X must contain it: state_lower={model.state_lower}, "
            f"state_upper={model.state_upper}; allowed: X containing the origin, "
            "or governor.tightening_center 'box_center' or 'setpoint'"
        )
    lo, hi, _ = tightened_sets(model, config)
    xs = model.state_setpoint
    if np.any(xs < lo) or np.any(xs > hi):
        raise ValueError(
            f"state_setpoint={xs.tolist()} lies outside the tightened "
            f"X_r=[{lo.tolist()}, {hi.tolist()}]; allowed: inside X_r (raise "
            "governor.tightening towards 1)"
        )


def coordinates_outside(model, symbol, x, lo, hi, bound_format):
    """ "symbol[i] (name) = x_i not in [lo_i, hi_i]" for each coordinate of x
    outside [lo, hi] (the bounds in ``bound_format``), joined; "" if none.

    Args:
        model: The model (its ``state_names``).
        symbol: The vector's name in the message, e.g. "x^s".
        x: The vector (n,).
        lo: The lower bounds (n,).
        hi: The upper bounds (n,).
        bound_format: The bounds' format spec, e.g. ".4g".
    """
    return ", ".join(
        f"{symbol}[{i}] ({model.state_names[i]}) = {x[i]:g} not in "
        f"[{lo[i]:{bound_format}}, {hi[i]:{bound_format}}]"
        for i in np.flatnonzero(~((x >= lo) & (x <= hi)))
    )


def _rounded(values):
    return np.round(np.asarray(values, dtype=float), 4).tolist()


def setpoint_problem(model, config, xs, sets=None):
    """Why ``xs`` cannot be the governor's set-point x^s, found before any
    solve, or None.

    In this order: x^s not finite; outside X_r; not an equilibrium of f̄
    (g(x^s) singular, or x^s − f̄(x^s, u^s) > 1e-8 with u^s = g(x^s)^†(x^s −
    f(x^s)), ``model.equilibrium_input``); or held only by a u^s outside U,
    outside Ū (what the learning authority leaves) or outside U_r.

    Args:
        model: The controller's model.
        config: The :class:`~drake_deepmpc.config.ControllerConfig`.
        xs: The set-point x^s.
        sets: ``tightened_sets(model, config)`` if the caller has them.

    Returns:
        (reason, message): the reason one of :data:`REFUSAL_REASONS` (all
        but "unreachable", which only a solve finds), the message what is
        wrong and what is allowed.
    """
    xs = np.asarray(xs, dtype=float)
    if not all_finite(xs):
        return "nonfinite", "it is not finite; allowed: a finite set-point x^s"
    lo, hi, u_r = sets or tightened_sets(model, config)
    coordinates = coordinates_outside(model, "x^s", xs, lo, hi, ".4g")
    if coordinates:
        return "outside", (
            f"it lies outside the tightened X_r=[{_rounded(lo)}, {_rounded(hi)}] "
            f"({coordinates}); allowed: inside X_r (raise governor.tightening "
            "towards 1 for a larger X_r)"
        )
    try:
        g = np.asarray(model.g(xs), dtype=float)
        s = np.linalg.svd(g, compute_uv=False)
        if not s[-1] > 1e-12 * max(s[0], 1.0):
            return "not_equilibrium", (
                f"g(x^s) is singular there (singular values {_rounded(s)}): no "
                "input holds x^s; allowed: an x^s where g is left-invertible"
            )
        us = model.equilibrium_input(xs)
        residual = xs - model.nominal_dynamics(xs, us)
    except (ArithmeticError, ValueError) as error:
        return "not_equilibrium", (
            f"f̄ cannot be evaluated there ({error}); allowed: an equilibrium of "
            "f̄ inside X"
        )
    if not np.all(np.abs(residual) <= EQUILIBRIUM_TOLERANCE):
        return "not_equilibrium", (
            "it is not an equilibrium of the nominal dynamics: x^s − f̄(x^s, "
            f"u^s) = {residual.tolist()} with u^s = g(x^s)^†(x^s − f(x^s)) = "
            f"{us.tolist()}, more than {EQUILIBRIUM_TOLERANCE:g} off; allowed: "
            "an x^s that some input holds, f̄(x^s, u^s) = x^s (e.g. a state at "
            "rest)"
        )
    tightening = config.governor.tightening
    most = largest_authority(model, us, tightening)
    authority = (
        f"lower learning_authority to at most {most:.4g}"
        if most >= 0
        else "no learning authority does: raise governor.tightening towards 1 "
        "or widen U (the effort limits)"
    )
    for name, (lower, upper), fix in (
        (
            "U",
            (model.input_lower, model.input_upper),
            "an x^s that an input inside U holds",
        ),
        (
            "Ū",
            reduced_input_bounds(model, config.learning_authority),
            f"u^s inside Ū = U less the learning authority u^a_max = "
            f"{config.learning_authority:g}: {authority}",
        ),
        (
            "U_r",
            u_r,
            f"u^s inside U_r = governor.tightening ({tightening:g}) × Ū: {authority}",
        ),
    ):
        if np.any(us < lower) or np.any(us > upper):
            return "not_equilibrium", (
                f"holding it takes u^s = {_rounded(us)} (in the model's input "
                f"units), outside {name} = {box_text(lower, upper)}; allowed: {fix}"
            )
    return None


def largest_authority(model, input_setpoint, tightening):
    """The largest u^a_max whose U_r still holds ``input_setpoint``, or a
    negative number when none does: U_r is Ū shrunk by ``tightening`` about
    its centre, so u^s needs ``|u^s − c| ≤ tightening·(w/2 − u^a_max)`` in each
    component (c, w the centre and width of U).

    Args:
        model: The :class:`~drake_deepmpc.models.ControlAffineModel` (U).
        input_setpoint: u^s, (m,).
        tightening: ``governor.tightening``, in (0, 1].
    """
    centre = 0.5 * (model.input_lower + model.input_upper)
    half_width = 0.5 * (model.input_upper - model.input_lower)
    offset = np.abs(np.asarray(input_setpoint, dtype=float) - centre)
    return float(np.min(half_width - offset / tightening))
