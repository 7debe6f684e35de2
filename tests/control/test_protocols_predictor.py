import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from testbed.control import plant, predictor, protocols
from testbed.errors import ConfigurationError


def test_sig_keeps_sign_for_negative_arguments():
    z = np.array([-8.0, -1.0, 0.0, 1.0, 8.0])
    np.testing.assert_allclose(protocols.sig(z, 1 / 3), [-2, -1, 0, 1, 2])
    assert not np.isnan(protocols.sig(-2.0, 7 / 9))


@given(st.floats(-1e6, 1e6, allow_nan=False), st.floats(-1e6, 1e6, allow_nan=False))
@settings(max_examples=200, deadline=None)
def test_fixed_time_law_is_odd_and_opposes_the_signal(a, b):
    law = protocols.FixedTimeProtocol(4, 4, 7, 9, gamma=0.5)
    z = np.array([[a], [b]])
    u = law.control(z)
    np.testing.assert_allclose(law.control(-z), -u)
    assert np.all(u * z <= 0)
    expected = -4 * protocols.sig(z, 2 - 7 / 9) - 4 * protocols.sig(z, 7 / 9) - 0.5 * np.sign(z)
    np.testing.assert_allclose(u, expected, rtol=1e-12, atol=1e-12)


def test_sgn_term_is_zero_at_consensus_and_boundary_layer_smooths_it():
    sharp = protocols.FixedTimeProtocol(1, 1, 1, 3, gamma=2.0)
    smooth = protocols.FixedTimeProtocol(1, 1, 1, 3, gamma=2.0, boundary_layer=0.1)
    assert sharp.control(np.zeros((1, 1)))[0, 0] == 0.0
    z = np.array([[0.01]])
    assert sharp.control(z)[0, 0] < -2.0
    np.testing.assert_allclose(smooth.control(z) - (sharp.control(z) + 2.0), -0.2, rtol=1e-9)


@pytest.mark.parametrize("m, n, message", [(2, 9, "odd"), (7, 8, "odd"), (9, 7, "smaller"), (-1, 3, "positive"),
                                           (1.5, 3, "odd integer")])
def test_bad_exponents_raise_with_the_rule(m, n, message):
    with pytest.raises(ConfigurationError, match=message):
        protocols.FixedTimeProtocol(1, 1, m, n)


def test_exact_sampled_sum_is_exact_on_a_known_sequence():
    dt, h = 0.01, 0.05  # 5 steps
    term = predictor.ExactSampledIntegral(h, dt, (1, 1), resum_every=7)
    sequence = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0] * 40
    for k, u in enumerate(sequence):
        term.push(np.array([[u]]))
        window = sequence[max(0, k - 4): k + 1]
        assert term.value()[0, 0] == pytest.approx(dt * sum(window), abs=1e-12)


def test_exact_sum_weights_a_fractional_step():
    term = predictor.ExactSampledIntegral(0.025, 0.01, (1, 1))  # 2.5 steps
    for u in (1.0, 10.0, 100.0, 1000.0):
        term.push(np.array([[u]]))
    assert term.value()[0, 0] == pytest.approx(0.01 * (1000 + 100) + 0.005 * 10)


def test_zhong_chain_has_static_gain_h_and_approaches_exact_for_slow_inputs():
    h, dt = 0.3, 0.001
    zhong = predictor.ZhongRationalIntegral(h, dt, (1, 1), sections=50)
    exact = predictor.ExactSampledIntegral(h, dt, (1, 1))
    for _ in range(3000):
        zhong.push(np.ones((1, 1)))
    assert zhong.value()[0, 0] == pytest.approx(h, rel=1e-9)
    zhong = predictor.ZhongRationalIntegral(h, dt, (1, 1), sections=50)
    errors = []
    for k in range(4000):
        u = np.array([[np.sin(0.5 * k * dt)]])
        zhong.push(u)
        exact.push(u)
        errors.append(abs(zhong.value() - exact.value())[0, 0])
    assert max(errors[1000:]) < 2e-3  # slow input: close to the exact integral
    few = predictor.ZhongRationalIntegral(h, dt, (1, 1), sections=2)
    fast_errors = []
    exact = predictor.ExactSampledIntegral(h, dt, (1, 1))
    for k in range(4000):
        u = np.array([[np.sin(30 * k * dt)]])
        few.push(u)
        exact.push(u)
        fast_errors.append(abs(few.value() - exact.value())[0, 0])
    assert max(fast_errors[1000:]) > 10 * max(errors[1000:])  # fast input, few sections: not close


def test_naive_quadrature_matches_for_smooth_input_only():
    h, dt = 0.3, 0.001
    naive = predictor.NaiveQuadratureIntegral(h, dt, (1, 1), nodes=6)
    exact = predictor.ExactSampledIntegral(h, dt, (1, 1))
    for k in range(2000):
        u = np.array([[1.0 + 0.1 * k * dt]])  # linear input: trapezoid is exact up to the hold
        naive.push(u)
        exact.push(u)
    assert naive.value()[0, 0] == pytest.approx(exact.value()[0, 0], rel=1e-3)


def test_unknown_integral_kind():
    with pytest.raises(ConfigurationError, match="exact"):
        predictor.make_integral("simpson", 0.3, 0.001, (2, 1))


def test_non_causal_delay_is_an_error_naming_the_robot():
    with pytest.raises(ConfigurationError, match=r"robot 6 is negative at t = 0\.575 s"):
        plant.DelayedIntegratorPlant(np.zeros(6), 1e-3, plant.DelayModel(0.3, 1.0), 10.0)


def test_plant_applies_each_robots_own_delay():
    delay = plant.DelayModel(0.01, offsets=(0.0, 0.02))
    p = plant.DelayedIntegratorPlant(np.zeros(2), 0.001, delay, 1.0)
    for k in range(100):
        p.step(np.ones((2, 1)))
    # robot 1 started moving after 10 ms, robot 2 after 30 ms
    np.testing.assert_allclose(p.x[:, 0], [0.090, 0.070], atol=1.5e-3)


@pytest.mark.parametrize("kind", ["exact", "zhong", "naive"])
def test_an_input_held_twice_as_long_equals_two_pushes(kind):
    """A loop that skips a frame pushes once with the longer hold; the integral must not notice."""
    rng = np.random.default_rng(4)
    inputs = rng.normal(size=(60, 3, 2))
    once = predictor.make_integral(kind, 0.3, 0.01, (3, 2), sections=20, nodes=6)
    twice = predictor.make_integral(kind, 0.3, 0.01, (3, 2), sections=20, nodes=6)
    for k, u in enumerate(inputs):
        if k % 7 == 3:
            once.push(u, duration=0.02)
            twice.push(u)
            twice.push(u)
        else:
            once.push(u)
            twice.push(u)
        np.testing.assert_allclose(once.value(), twice.value(), atol=1e-12)
    if kind != "zhong":
        # whole periods held stay on the ring buffer (the general held-time path is much slower)
        assert once._timed is None


def test_exact_integral_with_jittery_holds_matches_the_held_signal():
    rng = np.random.default_rng(5)
    term = predictor.ExactSampledIntegral(0.5, 1 / 30, (1, 1))
    holds, values = [], []
    for _ in range(80):
        hold = float(rng.uniform(0.02, 0.06))
        u = float(rng.normal())
        term.push(np.array([[u]]), duration=hold)
        holds.append(hold)
        values.append(u)
    # the integral of the last 0.5 s of the piecewise-constant input, computed independently
    ends = np.cumsum(holds)
    starts = ends - np.array(holds)
    now = ends[-1]
    overlap = np.clip(np.minimum(ends, now) - np.maximum(starts, now - 0.5), 0, None)
    assert term.value()[0, 0] == pytest.approx(float(overlap @ np.array(values)), abs=1e-12)
    with pytest.raises(ConfigurationError, match="duration > 0"):
        term.push(np.zeros((1, 1)), duration=0.0)
