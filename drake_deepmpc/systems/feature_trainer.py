"""The second network: trains the hidden layers on the replay buffer every
T_k and hands them to the main loop at t_j (Algorithm 3)."""

from __future__ import annotations

import copy
import time
from concurrent.futures import ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass

import numpy as np
from pydrake.common.containers import namedview
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus

from drake_deepmpc.learning.adaptation import make_projection
from drake_deepmpc.learning.training import (
    TrainingSettings,
    timed_training_round,
    training_round,
    worker_ready,
)
from drake_deepmpc.systems.adaptive_output_layer import HiddenParameters
from drake_deepmpc.systems.replay_buffer import BufferContents
from drake_deepmpc.systems.sampled_system import SampledSystem
from drake_deepmpc.worker_process import SharedWorker, WorkerProcess

#: The worker process of ``learning.training_worker: process``.
_TRAINING_WORKER = SharedWorker("learning.training_worker", worker_ready)


def training_process() -> WorkerProcess:
    """The worker process that trains for every trainer with
    ``learning.training_worker: process``: one per Python process, spawned
    and waited for on first use (a round is a pure function of its
    arguments, so one process serves every trainer and Context). As for any
    spawned process, a script that builds such a controller runs under
    ``if __name__ == "__main__":``."""
    return _TRAINING_WORKER.worker()


def _check_reaches_worker(pool, network):
    try:
        pool.submit(worker_ready, network).result()
    except BrokenProcessPool:
        raise
    except Exception as error:
        raise ValueError(
            f"network does not reach the training worker process ({error!r}); "
            "expected, with learning.training_worker 'process', a feature map "
            "that pickles: a module whose class is defined in an importable "
            "file (not in a notebook or __main__), or training_worker 'thread'"
        ) from None


class TrainingJob:
    """A training round, finished (synchronous mode) or running in a worker
    thread or process.

    Drake deep-copies abstract state on every unrestricted update; copies
    share the same future (its result is deterministic and never mutated), so
    copying never waits for the thread. The wall-clock figures (``duration``
    of the round, once done, and ``waited``, how long :meth:`result` blocked)
    are measurements only: nothing computed from them reaches the loop.

    Args:
        future: The running round's future, resolving to (parameters,
            duration); None for a finished round.
        result: A finished round's parameters; None while running.
        duration: [s] a finished round's wall time.
        size: The result's size, for the NaN result of a dead worker.
    """

    def __init__(self, future=None, result=None, duration=0.0, size=0):
        self._future = future
        self._result = result
        self.duration = duration
        self.waited = 0.0
        self._size = size  # of the result: NaN of it if the worker died

    def result(self) -> np.ndarray:
        """The trained parameters (waits for the worker if needed)."""
        if self._result is None:
            start = time.perf_counter()
            try:
                self._result, self.duration = self._future.result()
            except BrokenProcessPool:
                # The worker process died: the round is lost, and rejected.
                self._result = np.full(self._size, np.nan)
            self.waited = time.perf_counter() - start
            self._future = None
        return self._result

    def __deepcopy__(self, memo):
        copied = TrainingJob(self._future, self._result, self.duration, self._size)
        copied.waited = self.waited
        return copied


def acceptable(params, limit):
    """Trained parameters are accepted when finite and no entry exceeds ``limit``.

    Args:
        params: A round's result.
        limit: ``learning.max_parameter_magnitude``.
    """
    return bool(np.all(np.isfinite(params)) and np.max(np.abs(params)) <= limit)


#: The ``training_diagnostics`` output port: rounds ``released`` to the main
#: loop, rounds ``rejected`` (not finite, or an entry above
#: ``learning.max_parameter_magnitude``), the longest round's wall time
#: ``round_ms_max`` and ``overruns``, the rounds that took longer than their
#: window transfer_delay·Ts (counted when handed over).
TrainingDiagnostics = namedview(
    "TrainingDiagnostics", ["released", "rejected", "round_ms_max", "overruns"]
)


@dataclass
class TrainerState:
    """Everything the trainer carries between samples (lives in a Context)."""

    params: np.ndarray  # the second network's hidden layers; persist
    released_version: int  # j of the parameters on offer
    released: np.ndarray  # the parameters of φ_j on offer
    pending: TrainingJob | None = None
    release_step: int = 0  # t_j of the pending round
    rejected: int = 0  # rounds whose result was not finite or exploded
    start_time: float = 0.0  # the Simulator's initial time: sample 0
    # Wall-clock measurements (see TrainingJob), not inputs to anything.
    round_time_max: float = 0.0  # [s]
    overruns: int = 0  # rounds longer than transfer_delay·Ts
    waited: float = 0.0  # [s] the hand-overs so far blocked for
    # training_target "joint": the output layer trained with φ_j, flat.
    released_output_layer: np.ndarray | None = None

    def split(self, result):
        """(hidden-layer parameters, flat K or None) of a round's result:
        the parameters, followed by K with training_target "joint".

        Args:
            result: The round's flat result.
        """
        count = self.params.size
        return result[:count], (result[count:] if result.size > count else None)

    def __deepcopy__(self, memo):
        # Drake deep-copies the trainer's state at every sample's update. Its
        # arrays are replaced, never written in place (see advance), so a
        # copy shares them; the pending job copies as TrainingJob does.
        copied = object.__new__(TrainerState)  # copy.copy's result, faster
        copied.__dict__.update(self.__dict__)
        if self.pending is not None:
            copied.pending = copy.deepcopy(self.pending, memo)
        return copied

    def wait_so_far(self):
        """[s] the hand-overs blocked for, the pending round's included."""
        return self.waited + (self.pending.waited if self.pending else 0.0)

    def due(self, step):
        """The pending round is handed over at sample ``step`` (t_j).

        Args:
            step: The sample's index t/Ts.
        """
        return self.pending is not None and step >= self.release_step

    def offer(self, step, limit) -> HiddenParameters:
        """The parameters on offer to the main loop at sample ``step``: the
        pending round's at t_j if :func:`acceptable`, else the last released.

        Args:
            step: The sample's index t/Ts.
            limit: ``learning.max_parameter_magnitude``.
        """
        if self.due(step):
            result = self.pending.result()
            if acceptable(result, limit):
                return HiddenParameters(self.released_version + 1, *self.split(result))
        return HiddenParameters(
            self.released_version, self.released, self.released_output_layer
        )


class FeatureTrainer(SampledSystem):
    """Trains the hidden layers every ``training_period`` samples.

    .. pydrake_system::

        name: FeatureTrainer
        input_ports:
        - replay_buffer
        - output_layer
        output_ports:
        - hidden_parameters
        - training_diagnostics

    At T_k = k·``training_period`` (k >= 1) it trains its own copy of the
    hidden layers (the feature map's ``train``: the built-in MLP's SGD, or
    autograd and ``learning.optimizer`` for a torch network; minibatches from
    the seed (``learning.seed``, k)) on the buffer's pairs (``replay_buffer``, an
    abstract :class:`~drake_deepmpc.systems.replay_buffer.BufferContents`)
    with the output layer frozen at K_{T_k} (``output_layer``). The result is
    offered on ``hidden_parameters`` (an abstract
    :class:`~drake_deepmpc.systems.adaptive_output_layer.HiddenParameters`)
    from t_j = T_k + ``transfer_delay`` on; the trainer's parameters persist
    to the next round. With ``background_training`` the round runs in a
    worker thread between T_k and t_j (the paper's remote training thread),
    or with ``learning.training_worker: process`` in a worker process (no
    round then shares the interpreter's lock with the loop; one that dies
    is rejected; the process runs
    :func:`~drake_deepmpc.learning.training.training_round` on a pickled
    copy of the feature map, not an override of :meth:`train`); the result
    is the same. A round whose parameters are not
    finite or exceed ``learning.max_parameter_magnitude`` is rejected: the
    previous features stay. With ``learning.training_target: joint`` a
    round trains K too (from K_{T_k}, projected onto the output layer's set
    every step) and the offer carries it (``HiddenParameters.output_layer``);
    the round's result is then the parameters followed by K row by row.
    ``training_diagnostics`` is a :data:`TrainingDiagnostics` [released,
    rejected, round_ms_max, overruns]. The outputs depend
    only on the trainer's state and the time: no feedthrough.

    Args:
        model: The :class:`ControlAffineModel` (Ts, n, m).
        learning: The ``learning`` section, resolved for Ts (the
            controllers resolve the config once).
        learning_authority: u^a_max (the projection of K with
            ``training_target`` "joint").
        network: The feature map φ, a
            :class:`~drake_deepmpc.learning.feature_map.FeatureMap` (with
            ``training_worker: process``, one that pickles).
        initial_parameters: The parameters of φ_0, shared with the main loop.
    """

    def __init__(
        self, model, learning, learning_authority, network, initial_parameters
    ):
        super().__init__(model.time_step)
        self.network = network
        self.learning = copy.deepcopy(learning)
        self.time_step = model.time_step
        self._m = model.num_inputs
        # training_target "joint" projects K onto the layer's set every step.
        self.projection = make_projection(
            learning.projection,
            learning_authority,
            model.num_inputs,
            network.num_features - 1,
        )
        # Where rounds run: in the sample, in a thread of this trainer's, or
        # in the shared worker process (see :func:`training_process`).
        self._threads, self._in_process = None, False
        if learning.background_training and learning.training_worker == "process":
            # Spawned and ready before the first sample, and the feature map
            # shown to reach it.
            _check_reaches_worker(training_process(), network)
            self._in_process = True
        elif learning.background_training:
            self._threads = ThreadPoolExecutor(
                max_workers=1, thread_name_prefix="feature_trainer"
            )
        params0 = np.asarray(initial_parameters, dtype=float).copy()
        # Every sample, though only T_k and t_j change anything: Drake times
        # a periodic event as offset + k·period in floating point, so events
        # of period training_period·Ts miss the samples k·Ts by an ulp (the
        # paper's t_2 at 1.05 + 1.0 = 2.05 s, its sample 41 at 41·0.05 =
        # 2.0500000000000003 s). Such an event is a Simulator step of its
        # own: it splits a continuous plant's integration (the pendulum's
        # states move by 1e-13), and one an ulp late (training_period 8:
        # 0.45 + 6·0.4 s after the sample at 2.85 s) trains on the next K.
        self.declare_abstract_memory(self.initial_state(params0))
        n, p = model.num_states, network.num_features
        empty = BufferContents(np.zeros((0, n)), np.zeros((0, self._m)), None)
        self._buffer_port = self.DeclareAbstractInputPort(
            "replay_buffer", AbstractValue.Make(empty)
        )
        self._K_port = self.DeclareVectorInputPort("output_layer", p * self._m)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        # The step is (the offer, the diagnostics), on the state and the
        # time: no input reaches an output.
        self.declare_step("the trainer's offer", on_time=True)
        self.DeclareAbstractOutputPort(
            "hidden_parameters",
            lambda: AbstractValue.Make(HiddenParameters(0, params0)),
            lambda context, output: output.set_value(self.eval_step(context)[0]),
            prerequisites_of_calc={self.step_ticket()},
        )
        self.declare_step_output(
            "training_diagnostics",
            len(TrainingDiagnostics.get_fields()),
            lambda step: step[1],
        )

    @staticmethod
    def initial_state(initial_parameters) -> TrainerState:
        """The trainer's state before any round.

        Args:
            initial_parameters: The parameters of φ_0.
        """
        params = np.asarray(initial_parameters, dtype=float)
        return TrainerState(params.copy(), 0, params.copy())

    def train(self, params, K, states, labels, round_index) -> np.ndarray:
        """One training round k as a pure function (see the class doc); a
        round that raises returns NaN parameters, which the trainer rejects.

        Args:
            params: The trainer's hidden-layer parameters, trained from.
            K: K_{T_k}, (n_2+1, m), the output layer frozen for the round
                (with training_target "joint" trained from).
            states: The buffer's states, (count, n).
            labels: Their labels, (count, m).
            round_index: k, with ``learning.seed`` the seed of the
                minibatches.

        Returns:
            The trained parameters (followed by K, row by row, with
            training_target "joint").
        """
        return training_round(
            *self._round_arguments(params, K, states, labels, round_index)
        )

    def _round_arguments(self, params, K, states, labels, round_index):
        """:func:`~drake_deepmpc.learning.training.training_round`'s arguments."""
        settings = TrainingSettings(
            self.learning.sgd_iterations,
            self.learning.batch_size,
            self.learning.sgd_learning_rate,
            (self.learning.seed, round_index),
            self.learning.optimizer,
            dict(self.learning.optimizer_options),
        )
        joint = self.learning.training_target == "joint"
        projection = self.projection if joint else None
        return (self.network, params, K, states, labels, settings, projection)

    def _timed_train(self, *args):
        start = time.perf_counter()
        return self.train(*args), time.perf_counter() - start

    def is_training_step(self, step):
        """Sample ``step`` is some T_k, k >= 1.

        Args:
            step: The sample's index t/Ts.
        """
        return step > 0 and step % self.learning.training_period == 0

    def advance(self, state: TrainerState, step, read_inputs) -> TrainerState | None:
        """Algorithm 3's trainer at the end of sample ``step``, as a pure
        function: at t_j the pending round is released (or rejected), at T_k
        a new round starts on ``read_inputs()`` = (K_{T_k}, buffer contents).

        Args:
            state: The trainer's :class:`TrainerState` at the sample.
            step: The sample's index t/Ts.
            read_inputs: Reads (K_{T_k}, the buffer's contents), called only
                at T_k.

        Returns:
            The new state, or None when the sample changes nothing.
        """
        releasing, training = state.due(step), self.is_training_step(step)
        if not (releasing or training):
            return None
        new = copy.copy(state)
        if releasing:
            job = new.pending
            result = job.result()
            window = self.learning.transfer_delay * self.time_step
            new.round_time_max = max(new.round_time_max, job.duration)
            new.overruns += job.duration > window
            new.waited += job.waited
            if acceptable(result, self.learning.max_parameter_magnitude):
                params, output_layer = new.split(result)
                new.params, new.released = params, params
                new.released_output_layer = output_layer
                new.released_version += 1
            else:
                new.rejected += 1
            new.pending = None
        if training:
            K, contents = read_inputs()
            args = (
                new.params,
                K,
                contents.states.copy(),
                contents.labels.copy(),
                step // self.learning.training_period,
            )
            if self._threads is None and not self._in_process:
                params, duration = self._timed_train(*args)
                new.pending = TrainingJob(result=params, duration=duration)
            else:
                joint = self.learning.training_target == "joint"
                new.pending = TrainingJob(
                    future=self._submit(args),
                    size=new.params.size + (K.size if joint else 0),
                )
            new.release_step = step + self.learning.transfer_delay
        return new

    def _submit(self, args):
        if self._threads is not None:
            return self._threads.submit(self._timed_train, *args)
        # Without a worker the round is rejected, and the next one retries.
        return _TRAINING_WORKER.submit(
            timed_training_round, *self._round_arguments(*args)
        )

    def trainer_state(self, context) -> TrainerState:
        """The :class:`TrainerState` held in ``context``.

        Args:
            context: This system's Context.
        """
        return self.memory(context)

    def set_trainer_state(self, context, state: TrainerState):
        """Stores ``state`` in ``context`` (e.g. a saved network).

        Args:
            context: This system's Context, written.
            state: The :class:`TrainerState` stored.
        """
        self.set_abstract_memory(context, state)

    def _step_index(self, context, state):
        # ``state``: the TrainerState the caller has read from ``context``.
        return int(round((context.get_time() - state.start_time) / self.time_step))

    def _initialize(self, context, state):
        # Count samples from the Simulator's initial time, as the governor does.
        current = copy.copy(self.trainer_state(context))
        current.start_time = context.get_time()
        self.set_abstract_memory(state, current)
        return EventStatus.Succeeded()

    def calc_step(self, context, memory):
        offer = memory.offer(
            self._step_index(context, memory), self.learning.max_parameter_magnitude
        )
        # In TrainingDiagnostics' field order.
        diagnostics = np.array(
            [
                memory.released_version,
                memory.rejected,
                1e3 * memory.round_time_max,
                memory.overruns,
            ],
            dtype=float,
        )
        return offer, diagnostics

    def _read_inputs(self, context):
        K = self._K_port.Eval(context).reshape(self.network.num_features, self._m)
        return K, self._buffer_port.Eval(context)

    def update_memory(self, context, step, memory):
        # None leaves the state untouched, so that Drake keeps every cached
        # output of this sample (the MPC solve among them).
        return self.advance(
            memory,
            self._step_index(context, memory),
            lambda: self._read_inputs(context),
        )
