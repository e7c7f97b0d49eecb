"""The controller's systems built from a whole ControllerConfig as the
controllers build them: the config resolved for the model once, then each
system given its section."""

from drake_deepmpc.planning.reference_planner import ReferencePlanner
from drake_deepmpc.systems.adaptive_output_layer import AdaptiveOutputLayer
from drake_deepmpc.systems.disturbance_observer import DisturbanceObserver
from drake_deepmpc.systems.feature_trainer import FeatureTrainer
from drake_deepmpc.systems.reference_governor import ReferenceGovernor
from drake_deepmpc.systems.replay_buffer import ReplayBuffer
from drake_deepmpc.systems.tracking_mpc import TrackingMPC


def tracking_mpc(model, config):
    """The TrackingMPC of ``config``."""
    config = config.resolved(model)
    return TrackingMPC(model, config.mpc, config.learning_authority)


def reference_governor(model, config, default_plan=None):
    """The ReferenceGovernor of ``config``."""
    config = config.resolved(model)
    planner = ReferencePlanner(model, config)
    return ReferenceGovernor(
        model, planner, config.governor, config.mpc.horizon, default_plan
    )


def output_layer(model, config, network, initial_parameters):
    """The AdaptiveOutputLayer of ``config``."""
    config = config.resolved(model)
    return AdaptiveOutputLayer(
        model, config.learning, config.learning_authority, network, initial_parameters
    )


def feature_trainer(model, config, network, initial_parameters):
    """The FeatureTrainer of ``config``."""
    config = config.resolved(model)
    return FeatureTrainer(
        model, config.learning, config.learning_authority, network, initial_parameters
    )


def replay_buffer(model, config, network):
    """The ReplayBuffer of ``config``."""
    return ReplayBuffer(model, config.resolved(model).learning, network)


def disturbance_observer(model, config):
    """The DisturbanceObserver of ``config``."""
    config = config.resolved(model)
    return DisturbanceObserver(model, config.observer, config.learning_authority)
