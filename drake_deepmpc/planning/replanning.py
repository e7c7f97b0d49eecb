"""Where a reference governor's background re-plans run (``governor.
replan_worker``): in the governor's one re-plan thread, or in one spawned
worker process shared by every governor, which plans with a pickled
:class:`~drake_deepmpc.planning.reference_planner.ReferencePlanner`.

A re-plan is a pure function of the planner and its request, so where it
runs changes no bit of the plan: only which interpreter lock it holds.
"""

from __future__ import annotations

import contextlib
import functools
import pickle
import time
from concurrent.futures import ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool

import numpy as np

from drake_deepmpc.worker_process import SharedWorker


def _worker_ready():
    """What a new re-plan worker process runs first: this module's imports
    (pydrake's among them). Returns True."""
    return True


#: The worker process of ``governor.replan_worker: process``: a process-wide
#: resource, as a thread pool is; it holds no state of any run.
REPLAN_WORKER = SharedWorker("governor.replan_worker", _worker_ready)

#: The planners whose programs a worker process keeps: a sweep builds
#: governors on many configs, and a pair of N_ref = 100 programs is large
#: (docs/benchmarks.md, "Figures behind the code's choices").
_PLANNERS_KEPT = 4


class ReplanJob:
    """A Context's background re-plan: its request and the future of its
    answer.

    Scratch memory, not state: the request lives in the Context's discrete
    state and the re-plan is a pure function of it, so a Context without
    the job (a clone) starts it again and follows the same plan.
    """

    def __init__(self):
        self.request = None
        self._future = None

    def holds(self, request):
        """Whether this job re-plans ``request`` already.

        Args:
            request: [start, target], a re-plan's 2n-vector.
        """
        return self.request is not None and np.array_equal(self.request, request)

    def submit(self, request, future):
        """Holds ``future``, the answer to ``request`` (x^r_s, x^s).

        Args:
            request: [start, target], a re-plan's 2n-vector.
            future: The future of :meth:`ReferencePlanner.replan
                <drake_deepmpc.planning.reference_planner.ReferencePlanner.replan>`.
        """
        self.request, self._future = request, future

    def result(self, in_sample):
        """(plan or None, its wall time, how long this call waited) [s]; a
        re-plan whose worker process died is ``in_sample()`` instead.

        Args:
            in_sample: A function of no arguments that re-plans in this thread.
        """
        start = time.perf_counter()
        try:
            plan, duration = self._future.result()
        except BrokenProcessPool:
            waited = time.perf_counter() - start
            plan, duration = in_sample()
            return plan, duration, waited
        return plan, duration, time.perf_counter() - start

    def settle(self):
        """Waits until this job's re-plan, if any, is no longer solving (its
        answer, or error, kept for :meth:`result`)."""
        if self._future is not None:
            with contextlib.suppress(Exception):
                self._future.result()


class ReplanDispatch:
    """Starts a governor's background re-plans (each collected by its
    :meth:`ReplanJob.result`) where ``worker`` says: "thread" (one thread,
    on each Context's own programs) or "process" (:data:`REPLAN_WORKER`, on
    programs the worker builds once from the pickled planner).

    Either way the re-plans of all the governor's Contexts run one after
    another, as a worker process runs its calls: two SQP re-plans at once in
    two threads of one interpreter failed now and then (pybind11 refused the
    implicit conversion of the dynamics binding in ``GetDualSolution``).

    Args:
        planner: The governor's :class:`ReferencePlanner`.
        worker: ``governor.replan_worker``.

    Raises:
        ValueError: for "process" when the planner's model does not pickle
            or does not reach the worker process.
    """

    def __init__(self, planner, worker):
        self.planner = planner
        in_process = worker == "process"
        self._payload = _prepared_payload(planner) if in_process else None
        # A resource, as the worker process is: it holds no state of a run.
        self._thread = (
            None
            if in_process
            else ThreadPoolExecutor(1, thread_name_prefix="reference_governor")
        )

    @property
    def in_process(self) -> bool:
        """Whether the re-plans run in the worker process."""
        return self._payload is not None

    def start(self, job, request, programs):
        """Starts re-planning ``request`` in ``job`` (a Context's), unless it
        holds it already; ``programs()`` gives the Context's programs.

        Args:
            job: The Context's :class:`ReplanJob`.
            request: [start, target], a re-plan's 2n-vector.
            programs: A function of no arguments returning the Context's programs.
        """
        if job.holds(request):
            return
        job.settle()  # one re-plan at a time on the Context's programs
        request = request.copy()
        if self._payload is None:
            future = self._thread.submit(self.planner.replan, request, programs())
        else:
            future = REPLAN_WORKER.submit(_replan_in_worker, self._payload, request)
        job.submit(request, future)


def _prepared_payload(planner):
    """The pickled ``planner``, whose programs the worker process builds
    now (the first re-plan then builds nothing)."""
    try:
        payload = pickle.dumps(planner)
    except Exception as error:
        raise ValueError(
            "governor.replan_worker='process' is invalid for this model: a "
            f"re-plan in the worker process needs the model pickled ({error}); "
            "allowed: a model that pickles (a ControlAffineModel of Python "
            "functions, e.g. SkidSteerRobot, or a MultibodyPlantModel or "
            "SystemModel built from URDF/SDF text or a factory), or "
            "governor.replan_worker 'thread'"
        ) from None
    try:
        REPLAN_WORKER.worker().submit(_prepare, payload).result()
    except BrokenProcessPool:
        raise RuntimeError(
            "governor.replan_worker='process': the re-plan worker process "
            "died while building the governor's programs"
        ) from None
    except Exception as error:
        raise ValueError(
            f"governor.replan_worker='process' is invalid: the model does "
            f"not reach the re-plan worker process ({error!r}); allowed: a "
            "model whose class is defined in an importable file (not in a "
            "notebook), or governor.replan_worker 'thread'"
        ) from None
    return payload


@functools.lru_cache(maxsize=_PLANNERS_KEPT)
def _planner_and_programs(payload):
    """In the worker process: the planner of ``payload`` and its programs,
    built on first use. A cache, as a Context's programs are scratch: a
    re-plan is a pure function of its payload and request, whatever the
    programs solved before."""
    planner = pickle.loads(payload)
    return planner, planner.make_programs()


def _prepare(payload):
    """Builds ``payload``'s planner and programs in the worker process.
    Returns True."""
    _planner_and_programs(payload)
    return True


def _replan_in_worker(payload, request):
    """:meth:`ReferencePlanner.replan` of ``request`` in the worker process."""
    planner, programs = _planner_and_programs(payload)
    return planner.replan(request, programs)
