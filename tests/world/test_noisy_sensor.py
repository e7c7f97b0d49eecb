"""NoisySensor: x̃_k = x_k + v_k, v_k ~ N(0, diag(σ²)) drawn from the seed and
the sample index k alone."""

import numpy as np
import pytest

from drake_deepmpc.world.noisy_sensor import NoisySensor


def _measured(sensor, x, t):
    context = sensor.CreateDefaultContext()
    sensor.get_input_port().FixValue(context, x)
    context.SetTime(t)
    return sensor.get_output_port().Eval(context).copy()


def test_noisy_sensor_is_deterministic_per_sample():
    sensor = NoisySensor(0.1, [0.1, 0.2], seed=3)
    first = _measured(sensor, np.zeros(2), 0.3)
    np.testing.assert_array_equal(first, sensor.noise(3))
    np.testing.assert_array_equal(first, NoisySensor(0.1, [0.1, 0.2], 3).noise(3))
    assert not np.array_equal(first, sensor.noise(4))
    assert not np.array_equal(first, NoisySensor(0.1, [0.1, 0.2], 4).noise(3))


def test_the_measurement_is_the_state_plus_that_samples_noise():
    sensor = NoisySensor(0.05, [0.01, 0.0, 2.0], seed=7)
    x = np.array([1.0, -2.0, 3.0])
    # t = 7·Ts as the Simulator reaches it, a sum of steps: still sample 7.
    t = sum([0.05] * 7)
    measured = _measured(sensor, x, t)
    np.testing.assert_array_equal(measured, x + sensor.noise(7))
    np.testing.assert_array_equal(measured, sensor.measure(x, 7))
    assert measured[1] == x[1]  # σ = 0: that state is exact
    assert sensor.HasDirectFeedthrough(0, 0)


def test_noise_statistics_follow_sigma():
    std = np.array([0.1, 2.0])
    sensor = NoisySensor(0.05, std, seed=11)
    v = np.array([sensor.noise(k) for k in range(4000)])
    # Standard errors at 4000 draws: 1.6 % of σ for the mean, 1.1 % for σ.
    assert np.all(np.abs(v.mean(axis=0)) < 0.05 * std)
    np.testing.assert_allclose(v.std(axis=0), std, rtol=0.04)
    assert abs(np.corrcoef(v.T)[0, 1]) < 0.05  # independent per state
    assert abs(np.corrcoef(v[:-1, 0], v[1:, 0])[0, 1]) < 0.05  # and per sample


@pytest.mark.parametrize("std", [[0.1, -0.1], [[0.1, 0.1]]])
def test_a_bad_std_is_refused(std):
    with pytest.raises(ValueError, match="std=.*allowed"):
        NoisySensor(0.05, std)
