"""Deep MPC (learning-augmented tube MPC) as a Drake systems-framework diagram.

Start with :func:`drake_deepmpc.controllers.build_deep_mpc_controller` and
:mod:`drake_deepmpc.closed_loop`; the paper's experiment is in
:mod:`drake_deepmpc.experiments.paper`.
"""

import os

#: The package's version, read by pyproject.toml and shown by
#: ``drake-deepmpc --version``.
__version__ = "0.1.0"

#: Set to "1" by the notebook tests: notebooks then shorten themselves
#: (see :func:`short_mode`).
TEST_MODE_VARIABLE = "DRAKE_DEEPMPC_TEST_MODE"


def short_mode() -> bool:
    """True when notebooks should run a short version of themselves."""
    return os.environ.get(TEST_MODE_VARIABLE, "") == "1"


def sweep(*args, **kwargs):
    """The learning-authority sweep (:func:`drake_deepmpc.experiments.sweep.sweep`)."""
    from drake_deepmpc.experiments.sweep import sweep as run_sweep

    return run_sweep(*args, **kwargs)
