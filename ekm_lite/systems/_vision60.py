"""The Vision 60's joints and its observation vector: the layout its simulator and data share.

The legs are 0-2 front left, 4-6 back left, 8-10 front right, 12-14 back right (abduction,
hip, knee), with the same joint axes on both sides. The left-right mirror (body y -> -y) swaps
the sides: an abduction angle (about x) changes sign, a hip or knee angle (about y) does not.
"""

from __future__ import annotations

import numpy as np

ABDUCTION_JOINTS = (0, 4, 8, 12)  # position control within the URDF limits (+-0.43 rad)
HIP_KNEE_JOINTS = (1, 2, 5, 6, 9, 10, 13, 14)  # velocity control
ACTUATED = tuple(sorted(ABDUCTION_JOINTS + HIP_KNEE_JOINTS))  # the order of the 12 controls
ABD = [ACTUATED.index(j) for j in ABDUCTION_JOINTS]  # their columns in a control vector
HIP_KNEE = [ACTUATED.index(j) for j in HIP_KNEE_JOINTS]
OBSERVATIONS = (
    ("com_height",) + ("base_height",) + tuple(f"up_{a}" for a in "xyz")
    + tuple(f"vel_{a}" for a in "xyz") + tuple(f"omega_{a}" for a in "xyz")
    + tuple(f"q{j}" for j in ACTUATED) + tuple(f"dq{j}" for j in ACTUATED))

MIRROR_U = np.array([6, 7, 8, 9, 10, 11, 0, 1, 2, 3, 4, 5])  # control k <- control MIRROR_U[k]
MIRROR_U_SIGN = np.array([-1.0, 1.0, 1.0] * 4)
MIRROR_Y = np.concatenate([np.arange(11), 11 + MIRROR_U, 23 + MIRROR_U])
MIRROR_Y_SIGN = np.concatenate([[1.0, 1.0],  # COM and base height
                                [1.0, -1.0, 1.0],  # up axis: a vector
                                [1.0, -1.0, 1.0],  # linear velocity: a vector
                                [-1.0, 1.0, -1.0],  # angular velocity: a pseudovector
                                MIRROR_U_SIGN, MIRROR_U_SIGN])  # joint angles and speeds
