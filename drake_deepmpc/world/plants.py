"""The simulated plant an experiment's robot section selects."""


def make_plant(robot, model):
    """The true plant of ``robot`` (a section of
    :mod:`drake_deepmpc.experiments.robots`) for its controller's ``model``:
    ``robot.make_plant(model)``.

    Args:
        robot: The ``model:`` section of the experiment config.
        model: The controller's model.
    """
    return robot.make_plant(model)
