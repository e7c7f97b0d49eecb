"""The figures' axes: the tracking error's log axis starts where the errors
are."""

from types import SimpleNamespace

import numpy as np

from drake_deepmpc.closed_loop import SimulationLog
from drake_deepmpc.experiments.paper import RunResult
from drake_deepmpc.plotting import plot_tracking_error


def test_the_error_axis_starts_where_the_errors_are_not_at_x0():
    steps = 40
    reference = np.zeros((steps + 1, 2))
    runs = {}
    for name, scale in (("tube", 1e-1), ("deep", 1e-2)):
        states = reference.copy()
        # x_0 exactly on the reference, then errors of 1e-3·scale..scale.
        states[1:, 0] = scale * np.logspace(-3, 0, steps)
        runs[name] = RunResult(
            name, SimulationLog(np.arange(steps), states, {}), {}, reference
        )
    figure = plot_tracking_error(SimpleNamespace(time_step=0.05), runs)
    bottom, top = figure.axes[0].get_ylim()
    smallest = 1e-2 * 1e-3
    assert smallest / 10 < bottom <= smallest  # not ten decades below, at 1e-12
    assert top >= 1e-1
    # The exact x_0 is left out of each line, not drawn at a floor.
    for line in figure.axes[0].get_lines():
        assert np.isnan(line.get_ydata()[0])
