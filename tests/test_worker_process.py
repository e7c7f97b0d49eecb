"""The pipe-fed worker process: calls in order, answers to the right
caller, exceptions raised where collected, a death reported."""

import math
import os
import signal
import threading
import time
from concurrent.futures.process import BrokenProcessPool

import pytest

from drake_deepmpc.worker_process import WORKER_NICENESS, WorkerProcess


@pytest.fixture(scope="module")
def worker():
    worker = WorkerProcess()
    yield worker
    worker.shutdown()


def test_answers_reach_their_callers_whatever_the_order_of_collection(worker):
    futures = [worker.submit(math.factorial, k) for k in range(8)]
    assert [f.result() for f in reversed(futures)] == [
        math.factorial(k) for k in reversed(range(8))
    ]


@pytest.mark.skipif(not hasattr(os, "nice"), reason="no nice values on this OS")
def test_the_worker_runs_below_the_loops_priority(worker):
    # os.nice(0) is the calling process's nice value; 19 is the lowest priority.
    expected = min(os.nice(0) + WORKER_NICENESS, 19)
    assert worker.submit(os.nice, 0).result() == expected


def test_an_exception_is_raised_where_the_answer_is_collected(worker):
    failing = worker.submit(math.sqrt, -1.0)
    fine = worker.submit(math.sqrt, 4.0)
    with pytest.raises(ValueError, match="math domain error"):
        failing.result()
    assert fine.result() == 2.0


def test_threads_submit_and_collect_their_own_answers(worker):
    answers = {}

    def run(k):
        answers[k] = [worker.submit(pow, k, e).result() for e in range(20)]

    threads = [threading.Thread(target=run, args=(k,)) for k in (2, 3, 5)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert answers == {k: [k**e for e in range(20)] for k in (2, 3, 5)}


def test_a_dead_worker_is_reported_to_its_callers():
    worker = WorkerProcess()
    assert worker.submit(abs, -3).result() == 3
    os.kill(worker.pid, signal.SIGKILL)
    while worker.is_alive():  # the signal is delivered asynchronously
        time.sleep(0.01)
    with pytest.raises(BrokenProcessPool):
        worker.submit(abs, -3).result()
    worker.shutdown()


def test_an_interrupt_of_the_process_group_leaves_the_worker_serving(worker):
    # Ctrl-C, and Jupyter's kernel interrupt and shutdown, signal every
    # process of the group; the worker's owner handles it, the worker
    # neither dies nor prints a traceback.
    assert worker.submit(abs, -1).result() == 1  # serving, its handler set
    os.kill(worker.pid, signal.SIGINT)
    assert worker.submit(abs, -5).result() == 5
    assert worker.is_alive()


def test_an_answer_is_kept_for_every_copy_that_asks(worker):
    # Drake copies abstract state sharing the future: each copy may read it.
    future = worker.submit(abs, -7)
    assert [future.result() for _ in range(3)] == [7, 7, 7]
    failing = worker.submit(math.sqrt, -1.0)
    for _ in range(2):
        with pytest.raises(ValueError):
            failing.result()
