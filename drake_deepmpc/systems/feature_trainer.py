"""The second network: trains the hidden layers on the replay buffer every
T_k and hands them to the main loop at t_j (Algorithm 3)."""

from __future__ import annotations

import copy
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem

from drake_deepmpc.learning.training import train_hidden_layers
from drake_deepmpc.systems.replay_buffer import buffer_pairs


class TrainingJob:
    """A training round, finished (synchronous mode) or running in a thread.

    Drake deep-copies abstract state on every unrestricted update; copies
    share the same future (its result is deterministic and never mutated), so
    copying never waits for the thread.
    """

    def __init__(self, future=None, result=None):
        self._future = future
        self._result = result

    def result(self) -> np.ndarray:
        """The trained parameters (waits for the thread if needed)."""
        if self._result is None:
            self._result = self._future.result()
            self._future = None
        return self._result

    def __deepcopy__(self, memo):
        return TrainingJob(self._future, self._result)


def acceptable(theta, limit):
    """A trained θ is accepted when finite and no entry exceeds ``limit``."""
    return bool(np.all(np.isfinite(theta)) and np.max(np.abs(theta)) <= limit)


@dataclass
class TrainerState:
    """Everything the trainer carries between samples (lives in a Context)."""

    theta: np.ndarray  # the second network's hidden layers; persist
    released_version: int  # j of the parameters on offer
    released: np.ndarray  # θ_j on offer
    pending: TrainingJob | None = None
    release_step: int = 0  # t_j of the pending job
    rejected: int = 0  # rounds whose result was not finite or exploded
    start_time: float = 0.0  # the Simulator's initial time: sample 0

    def offer(self, step, limit):
        """(j, θ_j) on offer to the main loop at sample ``step``."""
        if self.pending is not None and step >= self.release_step:
            result = self.pending.result()
            if acceptable(result, limit):
                return self.released_version + 1, result
        return self.released_version, self.released


class FeatureTrainer(LeafSystem):
    """Trains the hidden layers every ``training_period`` samples.

    .. pydrake_system::

        name: FeatureTrainer
        input_ports:
        - replay_buffer
        - output_layer
        output_ports:
        - hidden_parameters

    At T_k = k·``training_period`` (k >= 1) it trains its own copy of the
    hidden layers by SGD (:func:`train_hidden_layers`; minibatches from the
    seed (``learning.seed``, k)) on the buffer's pairs with the output layer
    frozen at K_{T_k} (``output_layer``). The result is offered on
    ``hidden_parameters`` = [j, θ_j] from t_j = T_k + ``transfer_delay``
    on; the trainer's parameters persist to the next round. With
    ``background_training`` the round runs in a worker thread between T_k
    and t_j (the paper's remote training thread); the result is the same.
    A round whose parameters are not finite or exceed
    ``learning.max_parameter_magnitude`` is rejected: the previous features
    stay, and ``training_diagnostics`` = [rounds released, rounds rejected]
    counts it. The outputs depend only on the trainer's state and the time:
    no feedthrough.

    Args:
        model: The :class:`ControlAffineModel` (Ts, n, m).
        config: A :class:`ControllerConfig` (``learning`` section).
        network: The :class:`~drake_deepmpc.learning.FeatureNetwork`.
        initial_parameters: θ_0, shared with the main loop's network.
    """

    def __init__(self, model, config, network, initial_parameters):
        super().__init__()
        learning = config.learning
        self.network = network
        self.learning = copy.deepcopy(learning)
        self.time_step = model.time_step
        self._n, self._m = model.num_states, model.num_inputs
        self._executor = (
            ThreadPoolExecutor(max_workers=1, thread_name_prefix="feature_trainer")
            if learning.background_training
            else None
        )
        theta0 = np.asarray(initial_parameters, dtype=float).copy()
        self._state = self.DeclareAbstractState(
            AbstractValue.Make(TrainerState(theta0, 0, theta0.copy()))
        )
        width = 1 + learning.buffer_capacity * (self._n + self._m)
        p = network.num_features
        self._buffer_port = self.DeclareVectorInputPort("replay_buffer", width)
        self._K_port = self.DeclareVectorInputPort("output_layer", p * self._m)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(model.time_step, 0.0, self._update)
        deps = {self.time_ticket(), self.all_state_ticket()}
        self.DeclareVectorOutputPort(
            "hidden_parameters",
            1 + network.num_parameters,
            self._calc_output,
            prerequisites_of_calc=deps,
        )
        self.DeclareVectorOutputPort(
            "training_diagnostics",
            2,
            self._calc_diagnostics,
            prerequisites_of_calc=deps,
        )

    def train(self, theta, K, states, labels, round_index) -> np.ndarray:
        """One training round k as a pure function (see the class doc); a
        round that raises returns NaN parameters, which the trainer rejects."""
        try:
            return train_hidden_layers(
                self.network,
                theta,
                K,
                states,
                labels,
                iterations=self.learning.sgd_iterations,
                batch_size=self.learning.batch_size,
                learning_rate=self.learning.sgd_learning_rate,
                seed=(self.learning.seed, round_index),
            )
        except (RuntimeError, ValueError, FloatingPointError):
            return np.full_like(np.asarray(theta, dtype=float), np.nan)

    def trainer_state(self, context) -> TrainerState:
        """The :class:`TrainerState` held in ``context``."""
        return context.get_abstract_state(self._state).get_value()

    def set_trainer_state(self, context, state: TrainerState):
        """Stores ``state`` in ``context`` (e.g. a saved network)."""
        context.get_mutable_abstract_state(self._state).set_value(state)

    def _step_index(self, context):
        start = self.trainer_state(context).start_time
        return int(round((context.get_time() - start) / self.time_step))

    def _initialize(self, context, state):
        # Count samples from the Simulator's initial time, as the governor does.
        current = copy.copy(self.trainer_state(context))
        current.start_time = context.get_time()
        state.get_mutable_abstract_state(self._state).set_value(current)
        return EventStatus.Succeeded()

    def _calc_output(self, context, output):
        version, theta = self.trainer_state(context).offer(
            self._step_index(context), self.learning.max_parameter_magnitude
        )
        output.SetFromVector(np.concatenate([[float(version)], theta]))

    def _calc_diagnostics(self, context, output):
        state = self.trainer_state(context)
        output.SetFromVector([float(state.released_version), float(state.rejected)])

    def _update(self, context, state):
        step = self._step_index(context)
        current = self.trainer_state(context)
        releasing = current.pending is not None and step >= current.release_step
        training = step > 0 and step % self.learning.training_period == 0
        if not (releasing or training):
            # Leave the state untouched, so that Drake keeps every cached
            # output of this sample (the MPC solve among them).
            return EventStatus.DidNothing()
        new = copy.copy(current)
        if new.pending is not None and step >= new.release_step:
            result = new.pending.result()
            if acceptable(result, self.learning.max_parameter_magnitude):
                new.theta, new.released = result, result
                new.released_version += 1
            else:
                new.rejected += 1
            new.pending = None
        period = self.learning.training_period
        if step > 0 and step % period == 0:
            K = self._K_port.Eval(context).reshape(self.network.num_features, self._m)
            states, labels = buffer_pairs(
                self._buffer_port.Eval(context), self._n, self._m
            )
            args = (new.theta, K, states.copy(), labels.copy(), step // period)
            if self._executor is None:
                new.pending = TrainingJob(result=self.train(*args))
            else:
                new.pending = TrainingJob(
                    future=self._executor.submit(self.train, *args)
                )
            new.release_step = step + self.learning.transfer_delay
        state.get_mutable_abstract_state(self._state).set_value(new)
        return EventStatus.Succeeded()
