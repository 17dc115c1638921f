"""Angle and pose conventions between a robot and the service.

The service speaks one convention, ``"service"``: a turn (``angle_deg`` of a rotate answer) is in
degrees, **clockwise positive** seen from above (one AVD ``rotate_cw`` hop is +30), and the yaw
of a pose it stores is in degrees with the same sense; x and y pass through unchanged (the map
picture draws y up).

ROS follows REP 103: z up, angles **counter-clockwise positive** seen from above, in
**radians**. With ``Client(..., convention="rep103")`` the SDK converts both ways:

- ``label_node``'s ``rotate`` callback gets the turn in radians, counter-clockwise positive
  (a service ``angle_deg`` of +30 -> ``-pi/6``); ``turn_back`` turns by the opposite.
- ``pose=(x, y, yaw)`` is a REP 103 pose (yaw in radians, counter-clockwise); it is sent as
  ``x, y, -degrees(yaw)``. :func:`Convention.pose_from_service` turns a map node's pose back.

>>> rep = get_convention("rep103")
>>> round(rep.turn(30), 6), round(rep.turn(-60), 6)
(-0.523599, 1.047198)
>>> get_convention("service").turn(30)
30
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence, Union, overload

from scenepolicy_client.models import Pose, PoseLike

__all__ = ["Convention", "SERVICE", "REP103", "CONVENTIONS", "get_convention", "ConventionLike"]


@dataclass(frozen=True)
class Convention:
    """How the robot expresses turns and yaw: ``unit`` ``"deg"`` or ``"rad"``, ``clockwise``
    True when a positive angle turns clockwise seen from above."""

    name: str
    unit: str
    clockwise: bool

    def _scale(self) -> float:
        return 1.0 if self.unit == "deg" else math.pi / 180.0

    def _sign(self) -> float:
        return 1.0 if self.clockwise else -1.0

    def from_service_angle(self, angle_deg: float) -> float:
        """A service angle (degrees, clockwise positive) in this convention (unchanged in the
        service's own, so ``label_node`` hands ``rotate`` the service's int as before)."""
        if self.unit == "deg" and self.clockwise:
            return angle_deg
        return float(angle_deg) * self._sign() * self._scale() + 0.0   # + 0.0: no -0.0

    def to_service_angle(self, angle: float) -> float:
        """An angle of this convention as the service's degrees, clockwise positive."""
        return float(angle) * self._sign() / self._scale() + 0.0

    def turn(self, angle_deg: float) -> float:
        """The turn to make for a rotate answer's ``angle_deg``."""
        return self.from_service_angle(angle_deg)

    def pose_to_service(self, pose: PoseLike) -> PoseLike:
        """A pose of this convention as the service's ``(x, y, yaw_deg)``.

        Takes ``(x, y)`` / ``(x, y, yaw)``, a mapping with ``x``, ``y`` (``yaw`` optional) or an
        object with ``x``, ``y`` and ``yaw`` attributes; None stays None. In the service
        convention a pose is passed on unchanged."""
        if pose is None or self.name == SERVICE.name:
            return pose
        if isinstance(pose, Mapping):
            x, y, yaw = pose["x"], pose["y"], pose.get("yaw", 0.0)
        elif isinstance(pose, Sequence) and not isinstance(pose, (str, bytes)):
            if len(pose) not in (2, 3):
                raise ValueError(f"pose must be (x, y) or (x, y, yaw), got {pose!r}")
            x, y, yaw = pose[0], pose[1], (pose[2] if len(pose) == 3 else 0.0)
        elif all(hasattr(pose, a) for a in ("x", "y", "yaw")):  # a Pose, a ROS message...
            x, y, yaw = getattr(pose, "x"), getattr(pose, "y"), getattr(pose, "yaw")
        else:
            raise ValueError(f"pose must be (x, y[, yaw]), a mapping or an object with x, y, yaw; got {type(pose).__name__}")
        return float(x), float(y), self.to_service_angle(yaw)

    @overload
    def pose_from_service(self, pose: None) -> None: ...

    @overload
    def pose_from_service(self, pose: Pose | Mapping[str, float]) -> tuple[float, float, float]: ...

    @overload
    def pose_from_service(self, pose: Pose | Mapping[str, float] | None) -> tuple[float, float, float] | None: ...

    def pose_from_service(self, pose: Pose | Mapping[str, float] | None) -> tuple[float, float, float] | None:
        """A pose the service returned (a map node's ``pose``: mapping or object with x, y, yaw
        in the service's degrees) as ``(x, y, yaw)`` of this convention."""
        if pose is None:
            return None
        if isinstance(pose, Mapping):
            x, y, yaw = pose["x"], pose["y"], pose.get("yaw", 0.0)
        else:
            x, y, yaw = pose.x, pose.y, pose.yaw
        return float(x), float(y), self.from_service_angle(yaw)


SERVICE = Convention("service", unit="deg", clockwise=True)
REP103 = Convention("rep103", unit="rad", clockwise=False)
CONVENTIONS = {c.name: c for c in (SERVICE, REP103)}
ConventionLike = Union[str, Convention]


def get_convention(value: ConventionLike) -> Convention:
    """``"service"`` (degrees, clockwise positive: what the service speaks), ``"rep103"``
    (radians, counter-clockwise positive: ROS) or a :class:`Convention`."""
    if isinstance(value, Convention):
        if value.unit not in ("deg", "rad"):
            raise ValueError(f"convention unit must be 'deg' or 'rad', got {value.unit!r}")
        return value
    try:
        return CONVENTIONS[str(value).lower()]
    except KeyError:
        raise ValueError(f"unknown angle convention {value!r}; use one of {sorted(CONVENTIONS)}") from None
