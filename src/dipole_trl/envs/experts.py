"""Scripted privileged experts: a waypoint follower fed by each task's plan.

A task turns its privileged state (object poses, the receptacle, the lid) into a list of
:class:`Waypoint` right after reset; :class:`WaypointExpert` then produces the 9-d
absolute action of every control step: it moves the commanded end-effector target
towards the current waypoint at a bounded speed, turns the yaw at a bounded rate, sets
the finger targets, and advances once the hand itself is within ``tol`` of the waypoint
and ``hold`` more steps have passed (or after ``timeout`` steps, so a stuck plan still
ends). Action layout: ``[x, y, z, qw, qx, qy, qz, left, right]`` in the world frame.

When the executed command differs from the expert's own (noise injected into its
execution, DART: :mod:`dipole_trl.data.dart`), the expert continues from the executed
one, so its next action is the correction back onto the plan.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Waypoint", "WaypointExpert", "action_from"]


def action_from(pos, yaw: float, fingers: float) -> np.ndarray:
    """The 9-d action for a top-down hand at ``pos`` (world), turned by ``yaw`` about z."""
    out = np.empty(9, dtype=np.float32)
    out[:3] = pos
    out[3:7] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
    out[7:] = fingers
    return out


@dataclass
class Waypoint:
    """One target of a plan (world frame).

    Attributes:
        pos: end-effector (fingertip centre) position, metres [3].
        yaw: hand yaw about the world z axis, radians.
        fingers: finger target for each finger, metres (0 closed).
        speed: the largest move of the commanded target per control step, metres.
        hold: steps to wait once reached (lets fingers close or objects settle).
        tol: distance between the hand and ``pos`` that counts as reached, metres.
        timeout: steps after which the waypoint counts as reached anyway.
    """

    pos: np.ndarray
    yaw: float
    fingers: float
    speed: float = 0.025
    hold: int = 0
    tol: float = 0.012
    timeout: int = 60


class WaypointExpert:
    """Follows waypoints from a start pose; ``act(hand_pos)`` returns the next action.

    Args:
        waypoints: the plan.
        start_pos: the commanded target at reset (world) [3].
        start_yaw: the hand yaw at reset.
        start_fingers: the finger target at reset.
    """

    def __init__(
        self, waypoints: list[Waypoint], start_pos, start_yaw: float, start_fingers: float
    ) -> None:
        self.waypoints = waypoints
        self.target = np.asarray(start_pos, float).copy()
        self.yaw = float(start_yaw)
        self.fingers = float(start_fingers)
        self.index = 0
        self._steps = 0
        self._held = 0
        self.corrections = 0  # times the plan continued from a perturbed execution

    @property
    def done(self) -> bool:
        return self.index >= len(self.waypoints)

    #: An executed command farther than this from the expert's own (metres) was perturbed:
    #: the plan continues from it. Clean execution differs by float32 rounding only.
    REPLAN_TOL = 1e-4

    def act(self, hand_pos: np.ndarray, commanded_pos: np.ndarray | None = None) -> np.ndarray:
        """The next action, given the hand's position [3] and the executed command [3].

        ``commanded_pos`` (the commanded target the last action actually set; ``None``:
        the expert's own) replaces the expert's target when they differ by more than
        :attr:`REPLAN_TOL`, so a perturbed execution is corrected from where it went.
        """
        if commanded_pos is not None:
            commanded = np.asarray(commanded_pos, float)
            if np.linalg.norm(commanded - self.target) > self.REPLAN_TOL:
                self.target = commanded.copy()
                self.corrections += 1
        if not self.done:
            wp = self.waypoints[self.index]
            delta = np.asarray(wp.pos, float) - self.target
            dist = float(np.linalg.norm(delta))
            self.target = self.target + delta * min(1.0, wp.speed / max(dist, 1e-9))
            dyaw = math.remainder(wp.yaw - self.yaw, 2 * math.pi)
            self.yaw += max(-0.2, min(0.2, dyaw))
            self.fingers = wp.fingers
            self._steps += 1
            reached = dist <= wp.speed and np.linalg.norm(np.asarray(hand_pos) - wp.pos) < wp.tol
            if reached or self._steps >= wp.timeout:
                if self._held >= wp.hold or self._steps >= wp.timeout:
                    self.index += 1
                    self._steps = self._held = 0
                else:
                    self._held += 1
        return action_from(self.target, self.yaw, self.fingers)
