"""The six policy actions, in the fixed order of the Q-value vector.

Angles are yaw degrees; negative = counter-clockwise seen from above, positive = clockwise
(one AVD ``rotate_cw`` hop is +30 degrees).
"""

from __future__ import annotations

ACTIONS: tuple[str, ...] = ("rotate_-60", "rotate_-30", "rotate_0", "rotate_+30", "rotate_+60", "inherit")
ANGLES: tuple[int | None, ...] = (-60, -30, 0, 30, 60, None)
INHERIT: int = 5
ROTATE_0: int = 2
N_ACTIONS: int = len(ACTIONS)
VIEW_STEP_DEG: int = 30

DEFAULT_LABELS: tuple[str, ...] = ("bathroom", "bedroom", "dining_room", "kitchen", "living_room")


def view_hops(action: int, step_deg: int = VIEW_STEP_DEG) -> int:
    """Number of clockwise view hops an action moves (negative = counter-clockwise)."""
    angle = ANGLES[action]
    if angle is None:
        raise ValueError("inherit does not rotate")
    return angle // step_deg
