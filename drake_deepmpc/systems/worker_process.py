"""A worker process fed over a pipe by the thread that submits to it.

`concurrent.futures.ProcessPoolExecutor` hands each call to a manager thread
and a queue-feeder thread of the submitting process; waking them in a control
sample cost that sample 2.5–8 ms here (the interpreter lock passing between
the threads at its 5 ms switch interval), against 0.1–0.25 ms with the
interval at 0.5 ms. This worker has no helper thread in the submitting
process: :meth:`WorkerProcess.submit` pickles and writes the call in the
caller's thread, and :meth:`WorkerFuture.result` reads the answers there.
"""

from __future__ import annotations

import multiprocessing
import queue
import threading
from concurrent.futures.process import BrokenProcessPool


def _serve(connection):
    """The worker's loop: a reader thread drains the pipe into a queue, so a
    submitter's write never waits for a running call; calls run in order."""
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
    """The answer to one call of a :class:`WorkerProcess`."""

    def __init__(self, worker, job):
        self._worker, self._job = worker, job

    def result(self):
        """The call's return value (waits for it); raises what the call
        raised, or `BrokenProcessPool` if the worker died."""
        ok, value = self._worker.collect(self._job)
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
        """(ok, value) of ``job``, read from the pipe when it arrives."""
        with self._receive_lock:
            while job not in self._answers:
                try:
                    done, ok, value = self._connection.recv()
                except (EOFError, OSError) as error:
                    raise BrokenProcessPool("the worker process died") from error
                self._answers[done] = (ok, value)
            return self._answers.pop(job)

    def shutdown(self):
        """Ends the worker (a running call is abandoned)."""
        self._connection.close()
        self._process.kill()
        self._process.join()
