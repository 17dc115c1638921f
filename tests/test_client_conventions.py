"""The SDK's angle and pose conventions (scenepolicy_client.conventions): the service's degrees
clockwise-positive and ROS's REP 103 radians counter-clockwise-positive, and label_node with
convention="rep103" against a real server: a robot that turns in REP 103 terms sees the views
the service asked for."""

from __future__ import annotations

import asyncio
import math

import pytest

from scenepolicy_client import REP103, SERVICE, AsyncClient, Client, Convention, Recognized, get_convention
from sdk_walks import FakeRobot, path_of, walk


@pytest.mark.parametrize("angle_deg, rad", [(30, -math.pi / 6), (-30, math.pi / 6), (60, -math.pi / 3), (-60, math.pi / 3), (0, 0.0)])
def test_rep103_turns_are_counter_clockwise_radians(angle_deg, rad):
    assert REP103.turn(angle_deg) == pytest.approx(rad, abs=1e-12)
    assert REP103.to_service_angle(REP103.turn(angle_deg)) == pytest.approx(angle_deg, abs=1e-9)
    assert math.copysign(1, REP103.turn(0)) == 1.0   # no -0.0


def test_service_convention_is_the_identity():
    assert SERVICE.turn(30) == 30 and isinstance(SERVICE.turn(30), int)
    assert SERVICE.pose_to_service((1, 2, 90)) == (1, 2, 90)
    assert SERVICE.pose_from_service({"x": 1, "y": 2, "yaw": 90}) == (1.0, 2.0, 90.0)


def test_rep103_pose_to_and_from_the_service():
    # REP 103: yaw pi/2 = facing +y (a quarter turn counter-clockwise from +x) = -90 degrees clockwise
    assert REP103.pose_to_service((1.5, -0.4, math.pi / 2)) == pytest.approx((1.5, -0.4, -90.0))
    assert REP103.pose_to_service({"x": 1, "y": 2}) == (1.0, 2.0, 0.0)
    assert REP103.pose_to_service((3, 4)) == (3.0, 4.0, 0.0)
    assert REP103.pose_to_service(None) is None
    back = REP103.pose_from_service({"x": 1.5, "y": -0.4, "yaw": -90.0})
    assert back == pytest.approx((1.5, -0.4, math.pi / 2))
    with pytest.raises(ValueError, match=r"pose must be \(x, y\) or \(x, y, yaw\)"):
        REP103.pose_to_service((1, 2, 3, 4))
    with pytest.raises(ValueError, match="pose must be"):
        REP103.pose_to_service(object())


def test_get_convention():
    assert get_convention("rep103") is REP103 and get_convention("SERVICE") is SERVICE
    custom = Convention("deg-ccw", unit="deg", clockwise=False)
    assert get_convention(custom).turn(30) == -30.0
    with pytest.raises(ValueError, match=r"unknown angle convention 'ros'; use one of \['rep103', 'service'\]"):
        get_convention("ros")
    with pytest.raises(ValueError, match="unknown angle convention"):
        Client("http://127.0.0.1:1", convention="ros")




class Rep103Robot(FakeRobot):
    """Turns by radians, counter-clockwise positive (ROS): +pi/6 is one view counter-clockwise."""

    def rotate(self, rad: float) -> None:
        hops = -math.degrees(rad) / 30.0
        assert abs(hops - round(hops)) < 1e-9, rad
        self.turns.append(rad)
        self.at = self.home.rotated(self.at, int(round(hops)))


def test_label_node_rep103_sees_the_views_the_service_asked_for(server, home):
    path = path_of(home, seed=5)
    with Client(server.url) as ref:
        expected, firsts = walk(ref, "conv-ref", home, path)
        ref.end("conv-ref")
    assert any(a.decision == "rotate" for a in expected), "the path must make the robot turn"

    def strip(a):
        return a.model_dump(exclude={"robot_id", "timings_ms", "session_id", "new_session"})

    bot = Rep103Robot(home)
    got = []
    with Client(server.url, convention="rep103") as c:
        assert c.convention is REP103
        for t, view in enumerate(path):
            bot.at = view
            yaw = -math.radians(30 * view[1])      # the heading of view k in REP 103 terms
            got.append(c.label_node("conv-rep", bot.capture, bot.rotate, node_id=f"n{t}", new_path=t == 0,
                                    pose=(t, -t, yaw), turn_back=True))
            assert bot.at == view
        nodes = c.map("conv-rep").nodes
        c.end("conv-rep")
    assert [strip(a) for a in got] == [strip(a) for a in expected]
    assert bot.turns == pytest.approx([x for a in got if isinstance(a, Recognized) and a.decision == "rotate"
                                       for x in (-math.radians(a.angle_deg), math.radians(a.angle_deg))])
    # the service stores the yaw in its own convention; REP103.pose_from_service turns it back
    for t, (n, view) in enumerate(zip(nodes, path)):
        assert n.pose.yaw == pytest.approx(30 * view[1])
        assert REP103.pose_from_service(n.pose) == pytest.approx((t, -t, -math.radians(30 * view[1])))

    async def go():
        bot = Rep103Robot(home)
        out = []
        async with AsyncClient(server.url, convention=REP103) as ac:
            for t, view in enumerate(path):
                bot.at = view
                out.append(await ac.label_node("conv-async", bot.capture, bot.rotate, node_id=f"n{t}", new_path=t == 0))
            await ac.end("conv-async")
        return out

    assert [strip(a) for a in asyncio.run(go())] == [strip(a) for a in expected]
