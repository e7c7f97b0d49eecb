"""The derivatives of Drake's robots, by each ``jacobians`` mode: a horizon's
linearization (f̄, A, B at 40 knots) and the exact SQP's weighted Hessians,
per model. A benchmark: it prints a Markdown table, it asserts nothing.

    python benchmarks/derivatives.py
"""

from __future__ import annotations

import time

import numpy as np
from pydrake.examples import QuadrotorPlant
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from drake_deepmpc.models import MultibodyPlantModel, SystemModel

KNOTS = 40
REPEATS = 30
MODES = (None, "central_differences", "autodiff")


def multibody(url, n):
    def make(jacobians):
        plant = MultibodyPlant(0.0)
        Parser(plant).AddModels(url=url)
        plant.Finalize()
        return MultibodyPlantModel(
            plant,
            time_step=0.02,
            initial_state=np.full(n, 0.1),
            state_setpoint=np.zeros(n),
            state_lower=np.full(n, -3.0),
            state_upper=np.full(n, 3.0),
            effort_limits=np.full(plant.num_actuators(), 10.0),
            jacobians=jacobians,
        )

    return make


def quadrotor(jacobians):
    plant = QuadrotorPlant()
    hover = plant.m() * plant.g() / 4
    return SystemModel(
        plant,
        time_step=0.02,
        state_lower=np.full(12, -3.0),
        state_upper=np.full(12, 3.0),
        u_max=4 * hover,
        initial_state=np.zeros(12),
        state_setpoint=np.zeros(12),
        input_setpoint=np.full(4, hover),
        jacobians=jacobians,
    )


ROBOTS = {
    "pendulum": multibody("package://drake/examples/pendulum/Pendulum.urdf", 2),
    "cart-pole": multibody(
        "package://drake/examples/multibody/cart_pole/cart_pole.sdf", 4
    ),
    "acrobot": multibody("package://drake/examples/acrobot/Acrobot.urdf", 4),
    "quadrotor": quadrotor,
}


def times_ms(call, *args):
    out = []
    for _ in range(REPEATS):
        start = time.perf_counter()
        call(*args)
        out.append(1e3 * (time.perf_counter() - start))
    return np.percentile(out, [50, 99]).tolist() + [max(out)]


def main():
    print(
        f"| robot | jacobians → derivatives | linearization ({KNOTS} knots) ms "
        "p50 / p99 / max | Hessians ms p50 / p99 / max |\n|---|---|---|---|"
    )
    rng = np.random.default_rng(0)
    for name, make in ROBOTS.items():
        for mode in MODES:
            model = make(mode)
            X = rng.uniform(
                model.state_lower, model.state_upper, (KNOTS, model.num_states)
            )
            U = rng.uniform(-model.u_max, model.u_max, (KNOTS, model.num_inputs))
            W = rng.standard_normal(X.shape)
            lin = times_ms(model.nominal_linearization_batch, X, U)
            hess = times_ms(model.nominal_hessians_batch, X, U, W)
            print(
                f"| {name} | {mode} → {model.derivatives} | "
                + " / ".join(f"{t:.2f}" for t in lin)
                + " | "
                + " / ".join(f"{t:.2f}" for t in hess)
                + " |"
            )


if __name__ == "__main__":
    main()
