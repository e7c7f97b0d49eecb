"""Algorithm 3 as a plain Python loop over the systems' pure functions.

The Drake diagram is the implementation users run; this loop exists to check
it (the tests hold the Simulator's logs equal to it) and to time each part of
a controller step without the Simulator's overhead (``make bench``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import partial

import numpy as np

from drake_deepmpc.learning.feature_map import make_feature_map
from drake_deepmpc.planning.reference_planner import ReferencePlanner, reference_preview
from drake_deepmpc.systems.adaptive_output_layer import (
    AdaptiveOutputLayer,
    LearningMemory,
)
from drake_deepmpc.systems.disturbance_observer import (
    DisturbanceObserver,
    ObserverMemory,
)
from drake_deepmpc.systems.feature_trainer import FeatureTrainer
from drake_deepmpc.systems.replay_buffer import BufferContents, record
from drake_deepmpc.systems.tracking_mpc import TrackingMPC


@dataclass
class PlainLoopResult:
    """States x_0..x_T, inputs u_0..u_{T−1}, the reference, and per-step wall
    times [s] of each part of the controller."""

    states: np.ndarray
    controls: np.ndarray
    reference_states: np.ndarray
    mpc_failures: int
    times: dict = field(default_factory=dict)
    training_wait: np.ndarray = None  # per step: the hand-over's wait [s]

    def controller_step_times(self):
        """Per-step time of everything that computes u_t and its bookkeeping:
        adaptation + buffer + MPC. Training runs in its thread (or, in
        synchronous mode, inside the trainer's step, not timed here), and a
        wait for it at t_j is in ``training_wait``, not here."""
        return sum(np.asarray(t) for t in self.times.values())


def run_plain_loop(
    model, config, steps, learning=True, x0=None, observer=False, network=None
):
    """Runs Algorithm 3 (``learning``), observer MPC (``observer``, with
    ``learning`` false) or tube MPC for ``steps`` samples on the true plant,
    with the same systems' pure functions (and the same programs) the
    diagram uses; ``network`` as for
    :func:`~drake_deepmpc.controllers.build_deep_mpc_controller`.

    Args:
        model: The controller's model (its h is the plant's).
        config: The :class:`~drake_deepmpc.config.ControllerConfig`.
        steps: The number of samples.
        learning: Whether to run Algorithm 3's learning (Deep MPC).
        x0: The initial state, or None for the model's.
        observer: Whether to run observer MPC (with ``learning`` false).
        network: The feature map, or None.

    Returns:
        A :class:`PlainLoopResult`.
    """
    config = config.resolved(model)
    mpc = TrackingMPC(model, config.mpc, config.learning_authority)
    program = mpc.make_program()
    x = np.array(model.initial_state if x0 is None else x0, dtype=float)
    plan = ReferencePlanner(model, config).plan(x, model.state_setpoint)
    lc = config.learning
    if learning:
        network = make_feature_map(lc, model.num_states, network)
        params0 = network.initial_parameters(lc.seed)
        ua_max = config.learning_authority
        layer = AdaptiveOutputLayer(model, lc, ua_max, network, params0)
        trainer = FeatureTrainer(model, lc, ua_max, network, params0)
        memory = LearningMemory(
            np.zeros((network.num_features, model.num_inputs)), params0, 0, None
        )
        buffer = BufferContents(
            np.zeros((0, model.num_states)), np.zeros((0, model.num_inputs)), None
        )
        trainer_state = trainer.initial_state(params0)
    if observer:
        if learning:
            raise ValueError("observer=True needs learning=False")
        dob = DisturbanceObserver(model, config.observer, config.learning_authority)
        dob_memory = ObserverMemory(np.zeros(model.num_inputs), None)
    times = {"adaptation": [], "buffer": [], "mpc": []}
    previous, states, controls, failures = None, [x], [], 0
    waits = np.zeros(steps)
    for t in range(steps):
        ua = np.zeros(model.num_inputs)
        start = time.perf_counter()
        if learning:
            waited = trainer_state.wait_so_far()
            offer = trainer_state.offer(t, lc.max_parameter_magnitude)
            waits[t] = trainer_state.wait_so_far() - waited
            step = layer.step(memory, x, offer)
            ua = step.learning_control
        elif observer:
            dob_step = dob.step(dob_memory, x)
            ua = dob_step.learning_control
        times["adaptation"].append(time.perf_counter() - start - waits[t])
        xr, ur = reference_preview(plan, t, mpc.horizon)
        start = time.perf_counter()
        ms = mpc.solve(x, ua, xr, ur, previous, program)
        times["mpc"].append(time.perf_counter() - start)
        failures += not ms.solved
        u = ua + ms.control
        if observer:
            dob_memory = dob.next_memory(dob_step, x, u)
        if learning:
            # Algorithm 3's bookkeeping at the end of sample t.
            new_state = trainer.advance(
                trainer_state, t, lambda inputs=(step.K, buffer): inputs
            )
            trainer_state = new_state or trainer_state
            buffer_start = time.perf_counter()
            pair = (x, -ua)
            if lc.labels == "disturbance":
                n, m = model.num_states, model.num_inputs
                pair = step.disturbance_sample_vectors(n, m)
            features = None
            if lc.selection == "features":  # φ of the hidden layers used at t
                features = partial(network.features_rows, step.params)
            buffer = record(
                buffer, *pair, lc.buffer_capacity, lc.novelty_threshold, features
            )
            times["buffer"].append(time.perf_counter() - buffer_start)
            memory = LearningMemory(
                step.K, step.params, step.feature_version, (x, ms.control, step.phi)
            )
        else:
            times["buffer"].append(0.0)
        previous = (ms.states, ms.inputs)
        controls.append(u)
        x = model.true_dynamics(x, u)
        states.append(x)
    last = plan.states.shape[0] - 1
    reference = plan.states[np.minimum(np.arange(steps + 1), last)]
    return PlainLoopResult(
        np.array(states), np.array(controls), reference, failures, times, waits
    )
