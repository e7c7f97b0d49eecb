"""AlternatingTarget: x^s, then x^s + offset, switching every period."""

import numpy as np

from drake_deepmpc.world.alternating_target import AlternatingTarget


def test_the_target_switches_at_the_period(robot):
    offset = np.array([0.0, 0.1, 0.0, 0.2, 0.0])
    target = AlternatingTarget(robot, offset, period=3)
    assert target.num_input_ports() == 0
    assert target.get_output_port().size() == robot.num_states
    context = target.CreateDefaultContext()
    port = target.get_output_port()
    expected = [robot.state_setpoint, robot.state_setpoint + offset]
    for k in range(10):
        # t = k·Ts as the Simulator accumulates it (0.15000000000000002 at
        # k = 3), and a hair below: both are sample k.
        t = sum([robot.time_step] * k)
        for time in (t, max(t - 1e-12, 0.0)):
            context.SetTime(time)
            np.testing.assert_array_equal(port.Eval(context), expected[(k // 3) % 2])
