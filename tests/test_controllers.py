"""The controllers available so far: waypoint sequencing and the joint PD (validated limits)."""

from __future__ import annotations

import math

import pytest

from controllers.pd import JointPD
from controllers.waypoints import WaypointMission


def test_waypoint_mission_sequences_and_holds_the_last():
    m = WaypointMission([(5.0, 0.0), (5.0, 5.0)], acceptance_radius=0.5)
    assert not m.finished
    assert m(0.0, (0.0, 0.0, 0.0)) == (5.0, 0.0)
    assert m(1.0, (4.8, 0.1, 0.0)) == (5.0, 5.0)  # within 0.5 m: next waypoint
    assert m(2.0, (5.0, 4.9, 0.0)) == (5.0, 5.0) and m.finished
    m.reset()
    assert m.index == 0 and not m.finished


@pytest.mark.parametrize("args, needle", [(([],), "at least one"), (([(1.0,)],), "pairs"),
                                          (([(0.0, math.nan)],), "finite"), (([(0, 0)], 0.0), "positive")])
def test_waypoint_mission_validation(args, needle):
    with pytest.raises(ValueError, match=needle):
        WaypointMission(*args)


def test_joint_pd_law_and_saturation():
    pd = JointPD([100.0, 50.0], [10.0, 5.0], [20.0, 30.0])
    tau = pd(0.0, [0.0, 0.0, 0.0, 0.0], [0.1, 0.2])
    assert tau == pytest.approx([10.0, 10.0])
    assert pd(0.0, [0.0, 0.0, -1.0, 0.0], [1.0, 1.0]) == [20.0, 30.0]  # clipped at the limits
    assert pd(0.0, [0.0, 0.0, 100.0, 0.0], [0.0, 0.0]) == [-20.0, 0.0]


@pytest.mark.parametrize("kw, needle", [(dict(kp=[1.0], kd=[1.0, 2.0]), "one length"),
                                        (dict(kp=[-1.0], kd=[1.0]), ">= 0"),
                                        (dict(kp=[1.0], kd=[1.0], limit=0.0), "positive")])
def test_joint_pd_validation(kw, needle):
    with pytest.raises(ValueError, match=needle):
        JointPD(**kw)
