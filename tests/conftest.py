import sys

import numpy as np
import pytest

from drake_deepmpc.models.skid_steer import SkidSteerRobot
from tests.fixtures import paper_controller


@pytest.fixture(scope="session")
def robot():
    return SkidSteerRobot()


@pytest.fixture(scope="session")
def controller_config():
    return paper_controller()


@pytest.fixture(scope="session")
def planner(robot, controller_config):
    from drake_deepmpc.planning import ReferencePlanner

    return ReferencePlanner(robot, controller_config)


@pytest.fixture(scope="session")
def governor(robot, controller_config):
    from tests.fixtures import reference_governor

    return reference_governor(robot, controller_config)


@pytest.fixture(scope="session")
def paper_plan(planner, robot):
    return planner.plan(robot.initial_state, robot.state_setpoint)


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


@pytest.fixture
def switch_often():
    """Threads switch every microsecond (Python's default is 5 ms): two
    threads that share scratch memory then interleave inside an evaluation,
    and the answers differ from the serial ones."""
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    yield
    sys.setswitchinterval(interval)
