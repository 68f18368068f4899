"""Ground contact: the vehicle rests on its landing gear on the plane z = 0.

The centre of mass cannot go below ``gear_height_m`` (m, world z up). On
contact the vehicle stops: horizontal velocity and body rate are zeroed, the
vertical velocity keeps only its upward part, and roll and pitch are levelled
(yaw kept), as a vehicle standing on its legs. Thrust above the weight lifts
it off again. The downward speed at the moment of contact is the touchdown
speed (m/s).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ibvs_common.frames import quat_from_euler, yaw_of
from sitl_plant.rigid_body import RigidBodyState

__all__ = ["Contact", "ground_contact"]


@dataclass(frozen=True)
class Contact:
    """Whether the vehicle is on the ground, and the touchdown speed (m/s) if it just landed."""

    on_ground: bool
    touchdown_speed_m_s: float | None = None


_AIRBORNE = Contact(False)


def ground_contact(state: RigidBodyState, gear_height_m: float, was_on_ground: bool) -> tuple[RigidBodyState, Contact]:
    """Apply the ground to ``state``; returns the constrained state and the contact."""
    if state.position_m[2] > gear_height_m:
        return state, _AIRBORNE
    vz = float(state.velocity_m_s[2])
    touchdown = None if was_on_ground else max(-vz, 0.0)
    position = np.array([state.position_m[0], state.position_m[1], gear_height_m])
    velocity = np.array([0.0, 0.0, max(vz, 0.0)])
    level = quat_from_euler(0.0, 0.0, yaw_of(state.quat))
    return RigidBodyState(position, velocity, level, np.zeros(3)), Contact(True, touchdown)
