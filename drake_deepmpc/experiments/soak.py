"""The soak run: Deep MPC for many samples, with the set-point changing and
faults injected, watching memory and the step time for drift.

The logs are streamed: every ``chunk`` samples they are summarized and
cleared, so a run of any length holds at most one chunk of them.
"""

from __future__ import annotations

import resource
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from drake_deepmpc.closed_loop import ReplanWaits, TrainingWaits
from drake_deepmpc.controllers import build_deep_mpc_controller
from drake_deepmpc.planning.sets import REFUSAL_REASONS
from drake_deepmpc.systems.adaptive_output_layer import LearningDiagnostics
from drake_deepmpc.systems.reference_governor import GovernorDiagnostics
from drake_deepmpc.systems.tracking_mpc import MpcDiagnostics
from drake_deepmpc.worker_process import worker_pids
from drake_deepmpc.world.alternating_target import AlternatingTarget
from drake_deepmpc.world.faulty_sensor import FaultySensor
from drake_deepmpc.world.plant import ControlAffinePlant


@dataclass
class SoakResult:
    """What the soak run measured."""

    samples: int
    # Each sample's wall time less its wait for a training hand-over or a
    # background re-plan (the simulation, faster than real time, catching
    # up: no computation).
    step_ms: np.ndarray
    wait_ms: np.ndarray  # each sample's wait for a hand-over or a re-plan
    memory_mb: list = field(default_factory=list)  # (sample, resident MB)
    counts: dict = field(default_factory=dict)
    max_abs_u: float = 0.0
    wall_time: float = 0.0

    def window_p99(self, first, last):
        """p99 step time [ms] of samples first..last−1.

        Args:
            first: The window's first sample.
            last: One past its last sample.
        """
        return float(np.percentile(self.step_ms[first:last], 99))


def resident_memory_mb():
    """The resident memory now [MB] of this process and of its worker
    processes (training rounds, re-plans), which hold what their jobs
    allocate; this process's peak alone where /proc is missing."""
    if not Path("/proc/self/status").exists():
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    total = 0.0
    for pid in ["self", *worker_pids()]:
        try:
            lines = Path(f"/proc/{pid}/status").read_text().splitlines()
        except OSError:  # a worker that died since: its memory is freed
            continue
        total += sum(
            float(line.split()[1]) / 1024.0
            for line in lines
            if line.startswith("VmRSS:")
        )
    return total


def run_soak(
    model, controller_config, samples, target_period=1000, fault_period=997, chunk=1000
) -> SoakResult:
    """Deep MPC on ``model``'s plant for ``samples`` samples.

    Args:
        model: The controller's model (its h is the plant's).
        controller_config: The controller's
            :class:`~drake_deepmpc.config.ControllerConfig`.
        samples: The number of samples.
        target_period: The set-point switches every this many samples, so the
            governor re-plans (in the background, switching
            ``governor.replan_delay`` samples later).
        fault_period: The measured state is NaN every this many samples.
        chunk: Logs are summarized and cleared every this many samples.
    """
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("plant", ControlAffinePlant(model))
    sensor = builder.AddNamedSystem("sensor", FaultySensor(model, fault_period))
    offset = np.zeros(model.num_states)
    offset[1] = 0.2 * model.state_upper[1]  # a cross-track set-point change
    target = builder.AddNamedSystem(
        "target", AlternatingTarget(model, offset, target_period)
    )
    controller = builder.AddSystem(
        build_deep_mpc_controller(model, controller_config, name="deep_mpc")
    )
    builder.Connect(plant.GetOutputPort("state"), sensor.get_input_port())
    builder.Connect(sensor.get_output_port(), controller.get_input_port_state())
    builder.Connect(target.get_output_port(), controller.get_input_port_target())
    builder.Connect(controller.get_output_port_control(), plant.GetInputPort("control"))
    Ts = model.time_step
    loggers = {
        name: LogVectorOutput(controller.GetOutputPort(name), builder, Ts)
        for name in (
            "control",
            "mpc_diagnostics",
            "learning_diagnostics",
            "governor_diagnostics",
        )
    }
    simulator = Simulator(builder.Build())
    context = simulator.get_mutable_context()
    simulator.Initialize()
    result = SoakResult(samples, np.zeros(samples), np.zeros(samples))
    waits = TrainingWaits(controller.trainer(), context)
    replans = ReplanWaits(controller.governor(), context)
    counts = {"mpc_failures": 0, "state_faults": 0}
    plan_starts = set()
    start = time.perf_counter()
    for k in range(samples):
        begin, waited = time.perf_counter(), waits.total() + replans.total()
        simulator.AdvanceTo((k + 0.5) * Ts)
        result.wait_ms[k] = 1e3 * (waits.total() + replans.total() - waited)
        result.step_ms[k] = 1e3 * (time.perf_counter() - begin) - result.wait_ms[k]
        if (k + 1) % chunk == 0 or k + 1 == samples:
            data = {}
            for name, logger in loggers.items():
                log = logger.FindMutableLog(context)
                data[name] = log.data().copy()
                log.Clear()
            result.max_abs_u = max(
                result.max_abs_u, float(np.max(np.abs(data["control"])))
            )
            counts["mpc_failures"] += int(
                np.sum(MpcDiagnostics(data["mpc_diagnostics"]).solved == 0)
            )
            counts["state_faults"] += int(
                np.sum(LearningDiagnostics(data["learning_diagnostics"]).state_fault)
            )
            governor = GovernorDiagnostics(data["governor_diagnostics"])
            plan_starts |= set(governor.plan_start[governor.plan_start > 0].tolist())
            counts["replans"] = len(plan_starts)
            counts["refused_targets"] = sum(
                int(getattr(governor, f"refused_{reason}")[-1])
                for reason in REFUSAL_REASONS
            )
            counts["replan_overruns"] = int(governor.replan_overruns[-1])
            result.memory_mb.append((k + 1, resident_memory_mb()))
    result.counts = counts
    result.wall_time = time.perf_counter() - start
    state = plant.GetMyContextFromRoot(context).get_discrete_state_vector()
    counts["final_state_finite"] = bool(np.all(np.isfinite(state.CopyToVector())))
    return result
