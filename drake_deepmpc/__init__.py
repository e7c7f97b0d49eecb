"""Deep MPC (learning-augmented tube MPC) as a Drake systems-framework diagram.

Start with :func:`drake_deepmpc.controllers.build_deep_mpc_controller` and
:mod:`drake_deepmpc.closed_loop`; the paper's experiment is in
:mod:`drake_deepmpc.experiments.paper`.
"""

#: The package's version, read by pyproject.toml and shown by
#: ``drake-deepmpc --version``.
__version__ = "0.1.0"


def sweep(*args, **kwargs):
    """The learning-authority sweep (:func:`drake_deepmpc.experiments.sweep.sweep`)."""
    from drake_deepmpc.experiments.sweep import sweep as run_sweep

    return run_sweep(*args, **kwargs)
