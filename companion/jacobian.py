"""Body Jacobian of the image features: ``P = L cS_r`` (paper eq. 17).

``L`` (4, 6) maps the camera twist (camera frame) to feature rates; ``P`` (4, 6)
maps the body twist ``(v, omega)`` (body FLU, m/s and rad/s) to feature rates.

The camera is fixed to the body, looking down: ``cR_r = diag(1, -1, -1)`` takes
body FLU vectors into camera axes (x forward, y right, z down = body FRD). With
the camera at ``t_c`` (m, body FLU) from the centre of mass::

    cS_r = [[cR_r, -cR_r [t_c]x],
            [0,     cR_r      ]]

Deviation from the printed paper: eqs. 24 and 30 put an extra minus sign on
``P_sh1`` / ``P_sv1`` and eqs. 26 / 32 print the negated matrices. The plain
product above is what the finite-difference test confirms; at the centre of
mass ``P_sh1 = [[-1, 0, 0], [0, 1, 0]]`` and ``P_sv1 = [[0, 0, 1], [0, 0, 0]]``.
"""

from __future__ import annotations

import numpy as np

from ibvs_common.frames import CAMERA_FROM_BODY, skew

__all__ = ["camera_twist_transform", "body_jacobian"]


def camera_twist_transform(
    camera_offset_flu_m: np.ndarray, camera_from_body: np.ndarray = CAMERA_FROM_BODY
) -> np.ndarray:
    """``cS_r`` (6, 6): body twist (FLU, at the centre of mass) -> camera twist (camera frame)."""
    offset = np.asarray(camera_offset_flu_m, dtype=float)
    if offset.shape != (3,):
        raise ValueError(f"camera offset must have shape (3,), got {offset.shape}")
    out = np.zeros((6, 6))
    out[:3, :3] = camera_from_body
    out[:3, 3:] = -camera_from_body @ skew(offset)
    out[3:, 3:] = camera_from_body
    return out


def body_jacobian(
    interaction: np.ndarray,
    camera_offset_flu_m: np.ndarray = np.zeros(3),
    camera_from_body: np.ndarray = CAMERA_FROM_BODY,
) -> np.ndarray:
    """``P = L cS_r`` (4, 6): feature rates per body twist (v FLU m/s, omega FLU rad/s)."""
    interaction = np.asarray(interaction, dtype=float)
    if interaction.shape != (4, 6):
        raise ValueError(f"interaction matrix must have shape (4, 6), got {interaction.shape}")
    return interaction @ camera_twist_transform(camera_offset_flu_m, camera_from_body)
