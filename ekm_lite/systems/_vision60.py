"""The Vision 60's joints and its observation vector: the layout its simulator and data share.

The legs are 0-2 front left, 4-6 back left, 8-10 front right, 12-14 back right (abduction,
hip, knee), with the same joint axes on both sides.
"""

from __future__ import annotations

ABDUCTION_JOINTS = (0, 4, 8, 12)  # position control within the URDF limits (+-0.43 rad)
HIP_KNEE_JOINTS = (1, 2, 5, 6, 9, 10, 13, 14)  # velocity control
ACTUATED = tuple(sorted(ABDUCTION_JOINTS + HIP_KNEE_JOINTS))  # the order of the 12 controls
ABD = [ACTUATED.index(j) for j in ABDUCTION_JOINTS]  # their columns in a control vector
HIP_KNEE = [ACTUATED.index(j) for j in HIP_KNEE_JOINTS]
OBSERVATIONS = (
    ("com_height",) + ("base_height",) + tuple(f"up_{a}" for a in "xyz")
    + tuple(f"vel_{a}" for a in "xyz") + tuple(f"omega_{a}" for a in "xyz")
    + tuple(f"q{j}" for j in ACTUATED) + tuple(f"dq{j}" for j in ACTUATED))
