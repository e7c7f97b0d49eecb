"""The paper's controller config (``configs/paper.yaml``) and its sections
with some fields changed. Most tests were written against the paper's
values, which the package's defaults (for a robot at its own rate) are not."""

from drake_deepmpc.config import replace
from drake_deepmpc.experiments.config import load_config

_PAPER = load_config().controller


def paper_controller(**changes):
    """The paper's ControllerConfig with ``changes``."""
    return replace(_PAPER, **changes)


def paper_mpc(**changes):
    """The paper's TrackingMpcConfig with ``changes``."""
    return replace(_PAPER.mpc, **changes)


def paper_governor(**changes):
    """The paper's ReferenceGovernorConfig with ``changes``."""
    return replace(_PAPER.governor, **changes)


def paper_learning(**changes):
    """The paper's LearningConfig with ``changes``."""
    return replace(_PAPER.learning, **changes)
