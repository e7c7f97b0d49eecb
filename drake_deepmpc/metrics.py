"""Closed-loop metrics of one run (the names ``metrics.json`` uses)."""

from __future__ import annotations

from collections import Counter

import numpy as np

from drake_deepmpc.systems.adaptive_output_layer import LearningDiagnostics
from drake_deepmpc.systems.disturbance_observer import ObserverDiagnostics
from drake_deepmpc.systems.feature_trainer import TrainingDiagnostics
from drake_deepmpc.systems.replay_buffer import BufferDiagnostics
from drake_deepmpc.systems.tracking_mpc import (
    NOT_CONVERGED,
    MpcDiagnostics,
    status_name,
)


def status_counts(log, failed_only=False) -> dict:
    """{solver status: samples} of a run's ``mpc_diagnostics`` log, most
    common first (e.g. {"SolutionFound": 91, "IterationLimit": 9}); with
    ``failed_only``, the failed samples' statuses only.

    Args:
        log: A run's :class:`~drake_deepmpc.closed_loop.SimulationLog`.
        failed_only: Whether to count the failed samples only.
    """
    mpc = MpcDiagnostics(log["mpc_diagnostics"].T)
    codes = mpc.status[mpc.solved == 0] if failed_only else mpc.status
    return dict(Counter(status_name(code) for code in codes).most_common())


def _rms(rows):
    """sqrt(mean_t ||row_t||²) over the rows."""
    return float(np.sqrt(np.mean(np.sum(rows**2, axis=1))))


def closed_loop_metrics(
    model, log, reference_states, reference_cost, deadline=None, setpoint=None
):
    """Metrics of a run of T steps (u_0..u_{T−1}, x_0..x_T).

    Args:
        model: The controlled model (X, x^s).
        log: A :class:`~drake_deepmpc.closed_loop.SimulationLog`.
        reference_states: x^r_0..x^r_T, (T+1, n).
        reference_cost: The optimal value of eq. (8).
        deadline: The budget [s] of one sample's computation (None: Ts).
        setpoint: The x^s the run ends at (None: the model's).

    Returns:
        A dict: ``tracking_rms`` = sqrt(mean_t ||x_t − x^r_t||²) over t=0..T;
        ``final_error`` = ||x_T − x^s||; ``max_abs_u`` = max_t ||u_t||_inf;
        ``max_state_violation`` = the largest excursion of any x_t outside X;
        ``mpc_failures`` = samples whose solve did not succeed;
        ``mpc_not_converged`` = samples whose SQP stopped on its iteration
        limit (their last iterate applied);
        ``mpc_statuses`` = {solver status: samples} (:func:`status_counts`);
        ``controller_step_ms_median``, ``_p99``, ``_max`` = the wall time of
        one control period's computation (``log.step_ms``, waits for training
        excluded); ``deadline_misses`` = periods longer than ``deadline``;
        ``training_wait_ms_max`` = the longest wait for a training round;
        ``reference_cost``.
    """
    x = log.states
    mpc = MpcDiagnostics(log["mpc_diagnostics"].T)
    step_ms = log.step_ms
    budget_ms = 1e3 * (model.time_step if deadline is None else deadline)
    setpoint = model.state_setpoint if setpoint is None else setpoint
    return {
        "tracking_rms": _rms(x - reference_states),
        "final_error": float(np.linalg.norm(x[-1] - setpoint)),
        "max_abs_u": float(np.max(np.abs(log["control"]))),
        "max_state_violation": max(model.state_violation(xt) for xt in x),
        "mpc_failures": int(np.sum(mpc.solved == 0)),
        "mpc_not_converged": int(np.sum(mpc.status == NOT_CONVERGED)),
        "mpc_statuses": status_counts(log),
        "controller_step_ms_median": float(np.median(step_ms)),
        "controller_step_ms_p99": float(np.percentile(step_ms, 99)),
        "controller_step_ms_max": float(np.max(step_ms)),
        "deadline_misses": int(np.sum(step_ms > budget_ms)),
        "training_wait_ms_max": float(np.max(log.training_wait_ms)),
        "reference_cost": float(reference_cost),
    }


def learning_metrics(log, ua_max, projection):
    """Metrics of the learning in a Deep MPC run.

    Args:
        log: The run's :class:`~drake_deepmpc.closed_loop.SimulationLog`.
        ua_max: u^a_max.
        projection: The layer's
            :class:`~drake_deepmpc.learning.adaptation.Projection`.

    Returns:
        A dict: ``utilde_rms`` = sqrt(mean ||u^a_t + h(x_t)||²) over the last
        half of the run; ``projection_active_fraction`` = share of samples
        where eq. (15) scaled a column; ``ua_max`` = u^a_max used;
        ``state_faults`` = samples with a non-finite measured state;
        ``feature_faults`` = samples whose features φ_j(x_t) were not finite
        (u^a_t = 0 there); ``learning_control_clipped`` = samples in which a
        feature beyond ±1 took u^a_t past the projection's bound (clipped
        there); ``features_beyond_one`` = samples in which a feature
        φ_k(x_t), k >= 1, left [−1, 1] (the projections' assumption);
        ``training_rejections`` = training rounds rejected as non-finite or
        exploding; ``training_round_ms_max`` = the longest round's wall time;
        ``training_overruns`` = rounds longer than their window
        transfer_delay·Ts (counted when handed over); ``ua_peak_ratio`` =
        max_t ||u^a_t||_inf / u^a_max; ``at_bound_fraction_<i>`` = the share
        of samples in which column i of K_t lies on the projection's bound;
        ``utilde_rms_last_50`` = the ũ rms over the last 50 samples;
        ``buffer_sigma_min_{states,features}_{final,median}`` = σ_d of the
        replay buffer's data matrix of states x and of features φ_j(x)
        (``buffer_diagnostics``: 0 while it holds fewer than d points) at
        the last sample and the median over the run.
    """
    samples, m = log["learning_control"].shape
    K = log["output_layer"].reshape(samples, -1, m)
    at_bound = projection.norms(K) >= projection.radius * (1 - 1e-9)
    learning = LearningDiagnostics(log["learning_diagnostics"].T)
    training = TrainingDiagnostics(log["training_diagnostics"][-1])
    shared = _learning_control_metrics(log, ua_max)
    return {
        "utilde_rms": shared["utilde_rms"],
        "projection_active_fraction": float(np.mean(learning.projection_active)),
        "ua_max": shared["ua_max"],
        "state_faults": int(np.sum(learning.state_fault)),
        "feature_faults": int(np.sum(learning.feature_fault)),
        "learning_control_clipped": int(np.sum(learning.clipped)),
        "features_beyond_one": int(np.sum(learning.feature_peak > 1.0)),
        "training_rejections": int(training.rejected),
        "training_round_ms_max": float(training.round_ms_max),
        "training_overruns": int(training.overruns),
        "ua_peak_ratio": shared["ua_peak_ratio"],
        **{f"at_bound_fraction_{i}": float(np.mean(at_bound[:, i])) for i in range(m)},
        "utilde_rms_last_50": shared["utilde_rms_last_50"],
        **_buffer_metrics(BufferDiagnostics(log["buffer_diagnostics"].T)),
    }


def _buffer_metrics(buffer):
    metrics = {}
    for kind in ("states", "features"):
        sigma = getattr(buffer, f"sigma_min_{kind}")
        metrics[f"buffer_sigma_min_{kind}_final"] = float(sigma[-1])
        metrics[f"buffer_sigma_min_{kind}_median"] = float(np.median(sigma))
    return metrics


def _learning_control_metrics(log, ua_max):
    """What Deep and observer MPC share: ũ_t = u^a_t + h(x_t) rms over the
    last half and the last 50 samples, u^a_max and the peak |u^a| / u^a_max."""
    ua = log["learning_control"]
    utilde = ua + log["disturbance"]
    return {
        "utilde_rms": _rms(utilde[utilde.shape[0] // 2 :]),
        "ua_max": float(ua_max),
        "ua_peak_ratio": float(np.max(np.abs(ua))) / ua_max if ua_max > 0 else 0.0,
        "utilde_rms_last_50": _rms(utilde[-50:]),
    }


def hybrid_metrics(log) -> dict:
    """The hybrid's split of u^a: ``map_part_rms`` and ``observer_part_rms``,
    sqrt(mean ||·||²) over the run of the learned map's part and the
    observer's part of u^a_t (``map_control``, ``observer_part``).

    Args:
        log: A hybrid run's :class:`~drake_deepmpc.closed_loop.SimulationLog`.
    """
    return {
        "map_part_rms": _rms(log["map_control"]),
        "observer_part_rms": _rms(log["observer_part"]),
    }


def observer_metrics(log, ua_max):
    """Metrics of the disturbance observer in an observer-MPC run, named as
    their :func:`learning_metrics` counterparts.

    Args:
        log: An observer-MPC run's :class:`~drake_deepmpc.closed_loop.SimulationLog`.
        ua_max: The run's u^a_max.

    Returns:
        A dict: ``utilde_rms`` (last half) and ``utilde_rms_last_50`` of
        ũ_t = u^a_t + h(x_t); ``ua_max``; ``ua_peak_ratio`` = max_t
        ||u^a_t||_inf / u^a_max; ``at_bound_fraction`` = the share of samples
        with some ``|u^a_t,i|`` at u^a_max; ``state_faults``.
    """
    ua = log["learning_control"]
    at_bound = np.max(np.abs(ua), axis=1) >= ua_max * (1 - 1e-9) if ua_max > 0 else 0
    observer = ObserverDiagnostics(log["observer_diagnostics"].T)
    shared = _learning_control_metrics(log, ua_max)
    return {
        "utilde_rms": shared["utilde_rms"],
        "ua_max": shared["ua_max"],
        "state_faults": int(np.sum(observer.state_fault)),
        "ua_peak_ratio": shared["ua_peak_ratio"],
        "at_bound_fraction": float(np.mean(at_bound)),
        "utilde_rms_last_50": shared["utilde_rms_last_50"],
    }
