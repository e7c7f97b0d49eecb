"""A worker process fed over a pipe by the thread that submits to it.

`concurrent.futures.ProcessPoolExecutor` hands each call to a manager thread
and a queue-feeder thread of the submitting process; waking them in a control
sample costs that sample the interpreter lock passing between the threads at
its switch interval (docs/benchmarks.md, "Figures behind the code's
choices"). This worker has no helper thread in the submitting
process: :meth:`WorkerProcess.submit` pickles and writes the call in the
caller's thread, and :meth:`WorkerFuture.result` reads the answers there.

:class:`SharedWorker` keeps one such process per Python process for a kind of
job (the trainer's rounds, the governor's re-plans): started on first use,
restarted after a death. A worker runs :data:`WORKER_NICENESS` below the
priority of the process that started it: a round or a re-plan takes the
cores the control loop leaves, never the loop's.
"""

from __future__ import annotations

import multiprocessing
import os
import queue
import signal
import threading
from concurrent.futures import Future
from concurrent.futures.process import BrokenProcessPool

#: How far below its parent's OS priority a worker process runs (the nice
#: value it adds, where the OS has one).
WORKER_NICENESS = 10


def _serve(connection):
    """The worker's loop: a reader thread drains the pipe into a queue, so a
    submitter's write never waits for a running call; calls run in order.

    The worker ignores SIGINT: a Ctrl-C, or Jupyter interrupting or shutting
    down its kernel, signals the whole process group, and the interrupt is
    the submitting process's to handle. A worker ends when its pipe closes
    or its owner kills it (:meth:`WorkerProcess.shutdown`, or the exit of
    the owner, whose daemon child it is); interrupted in ``calls.get()`` it
    would print a ``KeyboardInterrupt`` traceback and drop its answers."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(os, "nice"):
        os.nice(WORKER_NICENESS)
    calls = queue.Queue()

    def read():
        try:
            while True:
                calls.put(connection.recv())
        except (EOFError, OSError):
            calls.put(None)  # the submitting process closed the pipe

    threading.Thread(target=read, daemon=True).start()
    while (call := calls.get()) is not None:
        job, function, args = call
        try:
            answer = (job, True, function(*args))
        except Exception as error:  # the caller's result() raises it
            answer = (job, False, error)
        try:
            connection.send(answer)
        except (OSError, ValueError):
            return
        except Exception as error:  # an answer or exception that does not pickle
            connection.send((job, False, RuntimeError(repr(error))))


class WorkerFuture:
    """The answer to one call of a :class:`WorkerProcess`, kept once read:
    an answer leaves the pipe when read, and copies of a Drake state that
    share this future may each ask for it.

    Args:
        worker: The :class:`WorkerProcess` that runs the job.
        job: The job's number.
    """

    def __init__(self, worker, job):
        self._worker, self._job = worker, job
        self._answer = None
        self._lock = threading.Lock()

    def result(self):
        """The call's return value (waits for it); raises what the call
        raised, or `BrokenProcessPool` if the worker died."""
        with self._lock:
            if self._answer is None:
                try:
                    self._answer = self._worker.collect(self._job)
                except BrokenProcessPool as error:
                    self._answer = (False, error)
        ok, value = self._answer
        if not ok:
            raise value
        return value


class WorkerProcess:
    """One spawned Python process that runs the calls submitted to it one
    after another. Safe to submit to and collect from several threads (two
    Contexts of one diagram)."""

    def __init__(self):
        context = multiprocessing.get_context("spawn")
        self._connection, child = context.Pipe()
        self._process = context.Process(target=_serve, args=(child,), daemon=True)
        self._process.start()
        child.close()
        # One lock a direction: a thread waiting for an answer never holds
        # up another's submission.
        self._send_lock, self._receive_lock = threading.Lock(), threading.Lock()
        self._next_job = 0
        self._answers = {}  # received for jobs nobody collected yet

    def submit(self, function, *args) -> WorkerFuture:
        """Sends ``function(*args)`` (both pickled) to the worker.

        Args:
            function: A picklable function.
            *args: Its picklable arguments.

        Raises:
            BrokenProcessPool: if the worker died.
        """
        with self._send_lock:
            job, self._next_job = self._next_job, self._next_job + 1
            try:
                self._connection.send((job, function, args))
            except (OSError, ValueError) as error:
                raise BrokenProcessPool("the worker process died") from error
        return WorkerFuture(self, job)

    def collect(self, job):
        """(ok, value) of ``job``, read from the pipe when it arrives.

        Args:
            job: The job's number.

        Raises:
            BrokenProcessPool: if the worker died.
        """
        with self._receive_lock:
            while job not in self._answers:
                try:
                    done, ok, value = self._connection.recv()
                except (EOFError, OSError) as error:
                    raise BrokenProcessPool("the worker process died") from error
                self._answers[done] = (ok, value)
            return self._answers.pop(job)

    @property
    def pid(self):
        """The worker's process id."""
        return self._process.pid

    def is_alive(self):
        """Whether the worker process is running (False once it ended, by
        :meth:`shutdown` or killed from outside)."""
        return self._process.is_alive()

    def shutdown(self):
        """Ends the worker (a running call is abandoned)."""
        self._connection.close()
        self._process.kill()
        self._process.join()


class SharedWorker:
    """The worker process of the configuration field ``field`` (e.g.
    ``"learning.training_worker"``): one per Python process, started and
    waited for on first use (it runs ``ready()`` first: its imports and any
    first-call machinery, so that neither the loop's first samples nor its
    first job pay for them), and started again after its worker died.

    A job is a pure function of its pickled arguments, so one process serves
    every system and Context of its kind. Each kind has its own: a worker
    runs its calls one after the other, and a re-plan queued behind a
    training round (or the reverse) would miss its window.

    Args:
        field: The configuration field that chose the worker, for messages.
        ready: The picklable function of no arguments it runs first.
    """

    def __init__(self, field, ready):
        self._field = field
        self._ready = ready
        self._worker = None
        # Two Contexts may start or restart the worker from two threads.
        self._lock = threading.Lock()
        _shared_workers.append(self)

    def worker(self) -> WorkerProcess:
        """The running worker process, started (and waited for) if none is.

        Raises:
            RuntimeError: if the process cannot start (a script without the
                ``if __name__ == "__main__":`` guard).
        """
        with self._lock:
            if self._worker is None:
                self._worker = self._started()
            return self._worker

    def _started(self):
        worker = WorkerProcess()
        # The interpreter's start and the imports now (once; docs/benchmarks.md
        # times it), not beside the loop's first samples nor in its first job.
        try:
            worker.submit(self._ready).result()
        except BrokenProcessPool:
            raise RuntimeError(
                f"{self._field}='process' could not start its worker process. "
                "A spawned process imports the main script again: run the code "
                'that builds the controller under `if __name__ == "__main__":`, '
                f"or use {self._field} 'thread'"
            ) from None
        return worker

    def restarted(self, broken) -> WorkerProcess:
        """A new worker process in place of ``broken``, whose worker died
        (once, should two systems find it broken).

        Args:
            broken: The :class:`WorkerProcess` found dead.
        """
        with self._lock:
            if self._worker is broken:
                broken.shutdown()
                self._worker = None  # should the start below fail
                self._worker = self._started()
            return self._worker

    def submit(self, function, *args):
        """``function(*args)`` in the worker process: its future. If an
        earlier job's worker died, a new one starts, inside this call
        (0.25–0.7 s: only after a death); if none can, the future fails with
        ``BrokenProcessPool``, as for a worker that dies while running the
        job.

        Args:
            function: A picklable function.
            *args: Its picklable arguments.
        """
        try:
            worker = self.worker()
            try:
                return worker.submit(function, *args)
            except BrokenProcessPool:
                return self.restarted(worker).submit(function, *args)
        except (BrokenProcessPool, RuntimeError):
            lost = Future()
            lost.set_exception(BrokenProcessPool(f"no {self._field} worker process"))
            return lost


#: Every :class:`SharedWorker`, for :func:`worker_pids`.
_shared_workers = []


def worker_pids():
    """The process ids of the shared worker processes running now (a soak
    run watches their memory with its own)."""
    return [shared._worker.pid for shared in _shared_workers if shared._worker]
