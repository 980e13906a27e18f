"""A tick that is infeasible with the hard wrench-rate limits degrades gracefully instead of freezing.

Found in review: after a reach with the right hand and a hand contact released, unloading the left
foot became infeasible at fz ≈ 0.97 N (the posture could not move the CoM fast enough for the right
foot's torque-rate limit) and, the held state being the same, every later tick failed. The solver
now widens the wrench-rate box for that one tick (status ``solved_relaxed_rates``).
"""

from seiko_teleop.controller import Phase, Retargeter


def test_unloading_with_a_saturated_posture_finishes_without_freezing(robot):
    rt = Retargeter(robot)
    rt.set_contact("left_hand", True, normal=[-1, 0, 0])
    statuses, failures = [], 0
    for k in range(7000):
        if k == 1250:
            rt.move("right_hand", delta=[0.2, 0, 0], speed=0.1)
        if k == 1500:
            rt.push("left_hand", 30.0)
        if k == 1900:
            rt.set_velocity("right_hand", [0, 0.05, 0.0], [0, 0, 0.2])
        if k == 2000:
            rt.push("left_hand", None)
            rt.set_contact("left_hand", False)
        if k == 2200:
            rt.set_contact("left_foot", False)
        report = rt.step()
        failures += not report.ok
        statuses.append(report.status)
    assert failures == 0
    assert rt.phase("left_foot") is Phase.DISABLED and rt.phase("left_hand") is Phase.DISABLED
    # the relaxation is rare: a handful of ticks out of 7000
    relaxed = statuses.count("solved_relaxed_rates")
    assert relaxed == rt.qp.relaxations and relaxed <= 20
    # the right foot carries the whole weight at the end, within 1 %
    assert abs(rt.wrench("right_foot")[2] - robot.total_mass * 9.81) < 0.01 * robot.total_mass * 9.81
