"""The tracking OCP of eqs. (9)–(13) written directly on CasADi + IPOPT (the
stack MPCTools is built on), for a side-by-side timing peer."""

from __future__ import annotations

import time
import warnings

import casadi as ca
import numpy as np

from drake_deepmpc.systems.tracking_mpc import first_input_bounds, shifted_guess


def _nominal_dynamics(model, x, u):
    """The model's own f̄(x, u) = f(x) + g(x) u on CasADi symbols: its f and g
    are numpy code, which numpy applies to the symbols element by element."""
    xs = np.array([x[i] for i in range(x.numel())], dtype=object)
    us = np.array([u[i] for i in range(u.numel())], dtype=object)
    with warnings.catch_warnings():
        # CasADi 3.8 warns that numpy's functions on its symbols follow the
        # legacy rule (a symbol in, a symbol out): the rule this relies on.
        warnings.simplefilter("ignore", FutureWarning)
        return ca.vertcat(*model.nominal_dynamics(xs, us))


class CasadiTrackingMpc:
    """Same cost, constraints and warm start as ``TrackingMPC``; IPOPT with
    CasADi's exact Hessian.

    Args:
        model: The :class:`SkidSteerRobot`.
        horizon: N.
        Q, R, Qf: Weights (n x n, m x m, n x n).
        u_bar: Ū as (lower, upper) m-vectors (``reduced_input_bounds``).
    """

    def __init__(self, model, horizon, Q, R, Qf, u_bar):
        self.model, self.N, self.u_bar = model, horizon, u_bar
        n, m, N = model.num_states, model.num_inputs, horizon
        self.n, self.m = n, m
        X = ca.SX.sym("X", n, N + 1)
        U = ca.SX.sym("U", m, N)
        XR = ca.SX.sym("XR", n, N + 1)
        UR = ca.SX.sym("UR", m, N)
        cost, residuals = 0, []
        for i in range(N):
            x, u = X[:, i], U[:, i]
            residuals.append(X[:, i + 1] - _nominal_dynamics(model, x, u))
            dx, du = x - XR[:, i], u - UR[:, i]
            cost += ca.mtimes([dx.T, Q, dx]) + ca.mtimes([du.T, R, du])
        dN = X[:, N] - XR[:, N]
        cost += ca.mtimes([dN.T, Qf, dN])
        z = ca.vertcat(ca.reshape(X, -1, 1), ca.reshape(U, -1, 1))
        p = ca.vertcat(ca.reshape(XR, -1, 1), ca.reshape(UR, -1, 1))
        nlp = {"x": z, "f": cost, "g": ca.vertcat(*residuals), "p": p}
        self.solver = ca.nlpsol(
            "tracking_mpc",
            "ipopt",
            nlp,
            {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes"}},
        )
        self.num_constraints = N * n

    def solve(self, x, ua, xr, ur, previous=None):
        """One sample; returns (u^m_t, (states, inputs), success, seconds)."""
        n, m, N = self.n, self.m, self.N
        guess_x, guess_u = shifted_guess(self.model, x, ua, ur, previous, self.u_bar)
        lbx = np.concatenate([np.full((N + 1) * n, -np.inf), np.tile(self.u_bar[0], N)])
        ubx = np.concatenate([np.full((N + 1) * n, np.inf), np.tile(self.u_bar[1], N)])
        lbx[:n] = ubx[:n] = x
        first = (N + 1) * n
        lbx[first : first + m], ubx[first : first + m] = first_input_bounds(
            self.model, ua
        )
        # CasADi reshapes column-major: X[:, i] is contiguous.
        z0 = np.concatenate([guess_x.ravel(), guess_u.ravel()])
        p = np.concatenate([np.asarray(xr).ravel(), np.asarray(ur).ravel()])
        start = time.perf_counter()
        result = self.solver(x0=z0, p=p, lbx=lbx, ubx=ubx, lbg=0, ubg=0)
        elapsed = time.perf_counter() - start
        z = np.asarray(result["x"]).ravel()
        states = z[:first].reshape(N + 1, n)
        inputs = z[first:].reshape(N, m)
        success = bool(self.solver.stats()["success"])
        return inputs[0].copy(), (states, inputs), success, elapsed
