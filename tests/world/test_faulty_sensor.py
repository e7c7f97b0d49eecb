"""FaultySensor: the state passed through, NaN at the fault samples."""

import numpy as np

from drake_deepmpc.world.faulty_sensor import FaultySensor

X = np.array([0.1, -0.2, 0.3, 0.4, -0.5])


def _faulty_samples(sensor, time_step, samples):
    context = sensor.CreateDefaultContext()
    sensor.get_input_port().FixValue(context, X)
    faulty = []
    for k in range(samples):
        context.SetTime(k * time_step)
        value = sensor.get_output_port().Eval(context)
        if np.all(np.isnan(value)):
            faulty.append(k)
        else:
            np.testing.assert_array_equal(value, X)
    return faulty


def test_nan_every_period_and_at_the_listed_samples(robot):
    sensor = FaultySensor(robot, period=4, steps=(1, 6))
    # Sample 0, a multiple of every period, is not a periodic fault.
    assert _faulty_samples(sensor, robot.time_step, 13) == [1, 4, 6, 8, 12]


def test_without_faults_the_state_passes_through(robot):
    assert _faulty_samples(FaultySensor(robot), robot.time_step, 10) == []
    sensor = FaultySensor(robot, steps=(0,))
    assert _faulty_samples(sensor, robot.time_step, 3) == [0]
