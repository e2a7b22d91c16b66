"""Where a door scene's panel is and how it looks: one frozen record per scene version.

A door turns about a vertical hinge; its angle runs from 0 (closed) to -pi/2 (fully open),
and every version opens away from the arm (+y). ``pointing`` says which way the closed
panel runs from the hinge: +1 along +x (Door-v1), -1 along -x (Door-v2). All positions are
world x, y.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PANEL_HALF_THICKNESS = 0.012
PANEL_HALF_HEIGHT = 0.1
PLATE_HALF_THICKNESS = 0.006


@dataclass(frozen=True)
class DoorGeometry:
    """A door panel: its hinge, half length, direction, colour and a visual top plate."""

    hinge: tuple[float, float]
    half_length: float
    pointing: int  # +1: the closed panel runs along +x from the hinge; -1: along -x
    rgba: tuple[float, float, float, float]
    # half width of a plate on the panel's top edge, drawn but without physics, so that the
    # steep camera sees the door as a bar at every angle (0: none)
    plate_half_width: float = 0.0
    # where along the panel the goal image's hand rests (0 hinge, 1 free end)
    goal_hand_reach: float = 0.8

    @property
    def length(self) -> float:
        return 2 * self.half_length

    def along(self, angle: float) -> np.ndarray:
        """Unit vector from the hinge to the panel's free end at ``angle``."""
        return np.array([self.pointing * np.cos(angle), -np.sin(angle)])

    def normal(self, angle: float) -> np.ndarray:
        """The panel's local +y axis at ``angle`` (unit, in the plane)."""
        return np.array([self.pointing * np.sin(angle), np.cos(angle)])

    def distance_to_panel(self, point: np.ndarray, angle: float) -> float:
        """Distance in the x-y plane from ``point`` to the panel's axis at ``angle``."""
        hinge, along = np.asarray(self.hinge), self.along(angle)
        reach = np.clip(np.dot(np.asarray(point) - hinge, along), 0.0, self.length)
        return float(np.linalg.norm(np.asarray(point) - (hinge + reach * along)))


DOOR_V1 = DoorGeometry(
    hinge=(-0.15, 0.72), half_length=0.15, pointing=1, rgba=(0.65, 0.42, 0.2, 1.0)
)
# Door-v2's door (`DoorV2Env`, docs/envs.md); its goal image's hand rests halfway along the
# panel because 0.8 of the way let more trials end on a lure.
DOOR_V2 = DoorGeometry(
    hinge=(-0.08, 0.72),
    half_length=0.125,
    pointing=-1,
    rgba=(0.95, 0.95, 0.95, 1.0),
    plate_half_width=0.12,
    goal_hand_reach=0.5,
)
