"""Figures of a run: the paper's Fig. 3 (states) and Fig. 4 (h, u^a, ũ)."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

#: One colour per controller and signal, the same in every figure, notebook
#: and Meshcat recording (visualization.RUN_COLORS).
COLORS = {
    "reference": "black",
    "tube": "tab:blue",
    "deep": "tab:red",
    "deep_l1": "tab:pink",
    "deep_fourier": "tab:brown",
    "observer": "tab:olive",
    "hybrid": "tab:purple",
    "oracle": "tab:gray",
    "disturbance": "tab:green",
    "utilde": "tab:cyan",
}
LABELS = {
    "reference": "reference $x^r$",
    "tube": "tube MPC",
    "deep": "Deep MPC",
    "deep_l1": "Deep MPC, ℓ1 ball",
    "deep_fourier": "Deep MPC, Fourier features",
    "observer": "observer MPC",
    "hybrid": "hybrid MPC (map + observer)",
    "oracle": "oracle, u^a = −h(x)",
    "disturbance": r"$h(x_t)$",
    "utilde": r"$\tilde u_t = u^a_t + h(x_t)$",
}
#: Room [in] right of the axes for a legend outside them.
LEGEND_WIDTH = 2.1


def legend_outside(ax, **options):
    """The legend of ``ax`` right of it, off the data.

    Args:
        ax: A matplotlib ``Axes``.
        **options: More keyword arguments of ``Axes.legend``.
    """
    return ax.legend(
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        borderaxespad=0.0,
        fontsize=8,
        frameon=False,
        **options,
    )


def _style(name):
    """The colour and legend label of ``name`` (a run or a signal)."""
    return {"color": COLORS.get(name), "label": LABELS.get(name, name)}


def _stacked_axes(rows, row_height, title):
    """A figure of ``rows`` axes stacked over one time axis, titled."""
    fig, axes = plt.subplots(rows, 1, figsize=(9, row_height * rows + 0.6), sharex=True)
    axes = np.atleast_1d(axes)
    axes[0].set_title(title)
    return fig, axes


def _finish_stacked(fig, axes):
    """Grids, the legend right of the top axes, the time label, the margins."""
    for ax in axes:
        ax.grid(alpha=0.3)
    legend_outside(axes[0])
    axes[-1].set_xlabel("time [s]")
    _fit_margins(fig)
    return fig


def _fit_margins(fig):
    """Fixed margins in inches around stacked axes, with room for a legend
    on the right: what tight_layout finds for these figures, without its
    text measuring (half the time of a ``run``'s figures)."""
    width, height = fig.get_size_inches()
    fig.subplots_adjust(
        left=0.9 / width,
        right=1.0 - LEGEND_WIDTH / width,
        bottom=0.5 / height,
        top=1.0 - 0.35 / height,
        hspace=0.12,
    )


def plot_states(model, results):
    """Fig. 3: each state of every controller against the reference, each
    axis scaled to the curves (X's bounds are far outside them).

    Args:
        model: The controllers' model.
        results: name -> :class:`~drake_deepmpc.experiments.paper.RunResult`.
    """
    fig, axes = _stacked_axes(model.num_states, 1.6, "States against the reference")
    first = next(iter(results.values()))
    t = np.arange(first.log.states.shape[0]) * model.time_step
    for i, ax in enumerate(axes):
        ax.plot(t, first.reference_states[:, i], "--", **_style("reference"))
        for name, r in results.items():
            ax.plot(t, r.log.states[:, i], **_style(name))
        ax.set_ylabel(model.state_names[i])
    return _finish_stacked(fig, axes)


#: An error below this fraction of a figure's largest is on the reference.
ON_REFERENCE = 1e-9


def plot_tracking_error(model, results):
    """||x_t − x^r_t|| of every controller against time, on a log scale: a
    3× difference between controllers, lost in the states plot, is a
    visible gap here.

    Args:
        model: The controllers' model.
        results: name -> :class:`~drake_deepmpc.experiments.paper.RunResult`.
    """
    fig, ax = plt.subplots(figsize=(9, 3.2))
    errors = {
        name: np.linalg.norm(r.log.states - r.reference_states, axis=1)
        for name, r in results.items()
    }
    # An error of rounding size (x_0 on the reference, exactly) has no place
    # on a log axis: it is left out, and the axis starts below the others.
    floor = ON_REFERENCE * max(np.max(error) for error in errors.values())
    lowest = np.inf
    for name, error in errors.items():
        t = np.arange(error.size) * model.time_step
        shown = np.where(error > floor, error, np.nan)
        lowest = min(lowest, np.nanmin(shown, initial=np.inf))
        ax.semilogy(t, shown, **_style(name))
    if np.isfinite(lowest):
        ax.set_ylim(bottom=lowest / 2)
    ax.set_title("Tracking error")
    ax.set_ylabel(r"$\|x_t - x^r_t\|$")
    ax.set_xlabel("time [s]")
    ax.grid(alpha=0.3, which="both")
    legend_outside(ax)
    _fit_margins(fig)
    return fig


def plot_inputs(model, results):
    """u_t of every controller with U's bounds, input_lower and input_upper.

    Args:
        model: The controllers' model.
        results: name -> :class:`~drake_deepmpc.experiments.paper.RunResult`.
    """
    fig, axes = _stacked_axes(model.num_inputs, 1.8, r"Inputs $u_t = u^a_t + u^m_t$")
    for i, ax in enumerate(axes):
        for name, r in results.items():
            u = r.log["control"]
            t = np.arange(u.shape[0]) * model.time_step
            ax.step(t, u[:, i], where="post", **_style(name))
        ax.axhline(
            model.input_upper[i], color="gray", lw=0.8, ls=":", label="bounds of U"
        )
        ax.axhline(model.input_lower[i], color="gray", lw=0.8, ls=":")
        ax.set_ylabel(model.input_names[i])
    return _finish_stacked(fig, axes)


def plot_learning(model, result, ua_max):
    """Fig. 4: h(x_t), u^a_t and ũ_t = u^a_t + h(x_t) of a Deep MPC run, with
    ±u^a_max, the bound u^a meets where it is lower (a column of K on eq.
    (16)'s ball reaches only W̄ on the bias: the paper's projection), and the
    samples t_j where a training round's φ_j is handed over (where u^a
    jumps).

    Args:
        model: The controller's model.
        result: The Deep MPC run's
            :class:`~drake_deepmpc.experiments.paper.RunResult`.
        ua_max: u^a_max.
    """
    h = result.log["disturbance"]
    ua = result.log["learning_control"]
    t = np.arange(h.shape[0]) * model.time_step
    title = rf"Learning: $h$, $u^a$ and $\tilde u$ ($u^a_{{max}}$ = {ua_max:.2f})"
    fig, axes = _stacked_axes(model.num_inputs, 2.0, title)
    released = result.log.signals.get("training_diagnostics")
    handovers = []
    if released is not None:
        handovers = t[:-1][np.diff(released[:, 0]) > 0]
    for i, ax in enumerate(axes):
        ax.plot(t, h[:, i], **_style("disturbance"))
        ax.plot(t, ua[:, i], color=COLORS["deep"], label=r"$u^a_t$")
        ax.plot(t, ua[:, i] + h[:, i], **_style("utilde"))
        ax.axhline(ua_max, color="gray", lw=0.8, ls=":", label=r"$\pm u^a_{max}$")
        ax.axhline(-ua_max, color="gray", lw=0.8, ls=":")
        projection = result.projection
        if projection is not None and projection.radius < ua_max:
            label = r"$\pm\bar W$ (eq. 16, on the bias)"
            ax.axhline(projection.radius, color="black", lw=0.8, ls="--", label=label)
            ax.axhline(-projection.radius, color="black", lw=0.8, ls="--")
        for k, t_j in enumerate(handovers):
            label = r"hand-over of $\varphi_j$ ($t_j$)" if k == 0 else None
            ax.axvline(t_j, color="gray", lw=0.8, alpha=0.6, label=label)
        ax.set_ylabel(model.input_names[i])
    return _finish_stacked(fig, axes)


def save_figures(model, results, out_dir, ua_max=None):
    """Writes ``states.png``, ``tracking_error.png``, ``inputs.png`` and,
    with a Deep MPC run, ``learning.png`` into ``out_dir``; returns the
    paths.

    Args:
        model: The controllers' model.
        results: name -> :class:`~drake_deepmpc.experiments.paper.RunResult`.
        out_dir: The directory, a `Path`.
        ua_max: u^a_max, for the learning figure.
    """
    paths = []
    figures = [
        ("states.png", plot_states(model, results)),
        ("tracking_error.png", plot_tracking_error(model, results)),
        ("inputs.png", plot_inputs(model, results)),
    ]
    if "deep" in results and "learning_control" in results["deep"].log.signals:
        figures.append(("learning.png", plot_learning(model, results["deep"], ua_max)))
    for name, fig in figures:
        path = out_dir / name
        fig.savefig(path, dpi=120)
        plt.close(fig)
        paths.append(path)
    return paths
