"""The estimation sections of the controller's configuration
(:class:`~drake_deepmpc.config.ControllerConfig`'s ``observer`` and
``estimator``): the offset-free baseline's disturbance observer and the
state estimator between the measurement and the controller."""

from dataclasses import dataclass, field

import numpy as np

from drake_deepmpc.validation import require, require_length, require_one_of


@dataclass
class ObserverConfig:
    """The disturbance observer of the offset-free MPC baseline
    (:class:`~drake_deepmpc.systems.disturbance_observer.DisturbanceObserver`)."""

    # γ of ŵ_t = (1 − γ) ŵ_{t−1} + γ · raw_t (1: the last step's disturbance).
    gain: float = 1.0

    def validate(self):
        """ValueError naming the field unless this section is usable."""
        require(0 < self.gain <= 1, "observer.gain", self.gain, "(0, 1]")


#: The values of ``estimator.kind``.
ESTIMATORS = ("none", "ekf", "ekf_disturbance")


@dataclass
class EstimatorConfig:
    """The state estimator between the measurement and the controller
    (:class:`~drake_deepmpc.systems.state_estimator.ExtendedKalmanFilter`):
    its x̂_t feeds the MPC, the governor, the observer and the learning."""

    # "none": the controller reads the measurement as x_t; "ekf": an
    # extended Kalman filter on the model with the controller's ĥ = −u^a;
    # "ekf_disturbance": the same filter with a disturbance state d, what ĥ
    # misses, estimated alongside x.
    kind: str = "none"
    # σ of the measurement noise per state, R = diag(σ²) (both filters).
    measurement_std: list[float] = field(default_factory=list)
    # σ per state of what the model with ĥ misses in one sample,
    # Q = diag(σ²) (both filters).
    process_std: list[float] = field(default_factory=list)
    # σ per input of d's random walk per sample, d_{t+1} = d_t + w_d, in the
    # model's input units; also d_0's prior (ekf_disturbance only).
    disturbance_std: list[float] = field(default_factory=list)

    def validate(self, model):
        """ValueError naming the field unless this section fits ``model``.

        Args:
            model: The controller's model.

        Raises:
            ValueError: naming the first ``estimator.`` field out of its allowed
                range.
        """
        require_one_of("estimator.kind", self.kind, ESTIMATORS)
        if self.kind == "none":
            return
        n, m = model.num_states, model.num_inputs
        require_length("estimator.measurement_std", self.measurement_std, n)
        require_length("estimator.process_std", self.process_std, n)
        r, q = np.asarray(self.measurement_std), np.asarray(self.process_std)
        require(
            np.all(r > 0) and np.all(np.isfinite(r)),
            "estimator.measurement_std",
            r.tolist(),
            "finite entries > 0 (R ≻ 0; an exact state needs no estimator)",
        )
        require(
            np.all(q >= 0) and np.all(np.isfinite(q)),
            "estimator.process_std",
            q.tolist(),
            "finite entries >= 0",
        )
        if self.kind != "ekf_disturbance":
            return
        require_length("estimator.disturbance_std", self.disturbance_std, m)
        d = np.asarray(self.disturbance_std)
        require(
            np.all(d > 0) and np.all(np.isfinite(d)),
            "estimator.disturbance_std",
            d.tolist(),
            "finite entries > 0 (0 would never move d̂ from 0: use kind ekf)",
        )
