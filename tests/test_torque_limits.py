"""Eq. (12): the adapted torque bound, driven by scripted measured torques."""

import numpy as np

from seiko_teleop.controller.estimation import TorqueLimitAdaptation

DT = 0.002


def make(tau_max=100.0):
    return TorqueLimitAdaptation(np.array([tau_max]), margin=1.0, low_margin=np.array([10.0]),
                                 recovery_rate=10.0, dt=DT)


def test_bound_clamps_to_flex_torque_when_measurement_exceeds_limit():
    a = make()
    # measured 105 N·m > τmax = 100 while the model predicts 80 N·m: bound := 80 + ε1 = 81 N·m
    limit = a.update(np.array([105.0]), np.array([80.0]))
    assert limit[0] == 81.0
    # it does not creep up while the measurement stays high, even if τ_flex rises
    for _ in range(100):
        limit = a.update(np.array([105.0]), np.array([85.0]))
    assert limit[0] == 81.0
    # the sign of the torque does not matter
    b = make()
    assert b.update(np.array([-105.0]), np.array([-70.0]))[0] == 71.0


def test_hysteresis_band_holds_then_relaxes_at_recovery_rate_and_never_exceeds_tau_max():
    a = make()
    a.update(np.array([105.0]), np.array([60.0]))        # bound 61 N·m
    # inside the hysteresis band (τmax − ε3 = 90 ≤ |τ| ≤ 100): unchanged
    for _ in range(50):
        limit = a.update(np.array([95.0]), np.array([60.0]))
    assert limit[0] == 61.0
    # below the band: relaxes by ε2 = 10 N·m/s × dt = 0.02 N·m per tick
    history = [a.update(np.array([50.0]), np.array([60.0]))[0] for _ in range(1000)]
    steps = np.diff(history)
    np.testing.assert_allclose(steps[:100], 10.0 * DT, atol=1e-12)
    assert abs(history[999] - 81.0) < 1e-9                 # 61 + 1000 × 0.02 N·m
    later = [a.update(np.array([50.0]), np.array([60.0]))[0] for _ in range(5000)]
    assert later[-1] == 100.0                              # capped at τmax ...
    assert max(later) <= 100.0                             # ... at every tick: no overshoot
    reached = later.index(100.0)
    assert abs(reached - (100.0 - 81.0) / (10.0 * DT)) <= 1      # ticks: 10 N·m/s from 81 N·m, ≈ 950


def test_vectorised_joints_are_independent():
    a = TorqueLimitAdaptation(np.array([100.0, 50.0]), 1.0, np.array([10.0, 5.0]), 10.0, DT)
    limit = a.update(np.array([120.0, 10.0]), np.array([30.0, 40.0]))
    np.testing.assert_array_equal(limit, [31.0, 50.0])
    # then joint 2 clamps while joint 1 relaxes: each follows its own measurement
    limit = a.update(np.array([10.0, 60.0]), np.array([35.0, 20.0]))
    np.testing.assert_allclose(limit, [31.0 + 10.0 * DT, 21.0], atol=1e-12)
