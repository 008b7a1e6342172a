"""Example 1: the RV-M1 model, forward and inverse kinematics, underactuation.

Run: python examples/01_kinematics.py
"""

import math

import numpy as np

import vservo
from vservo.geometry import pose_from_xyz_rpy
from vservo.robots import classify_singularities

arm = vservo.load_robot("rv-m1")
q = np.radians([0.0, 16.0, -63.0, -43.0, 0.0])  # the grasp view of thesis-pose1
T_base_flange = arm.fk(q)
print("flange at", np.round(T_base_flange[:3, 3], 4), "m")

# A pose the 5-DOF arm cannot take exactly: the tool tilted 30 deg out of the arm plane.
T_request = pose_from_xyz_rpy([0.0, 0.35, 0.2], np.radians([0.0, 150.0, 0.0]))
ik = arm.ik(T_request, q_near=q)
print("chosen solution", np.round(np.degrees(ik.q), 2), "deg")
print("rotation given up", round(math.degrees(ik.dropped_rotation_rad), 3), "deg")
for s in ik.solutions:
    print(f"  {s.label:<20} inside limits: {s.within_limits}")

report = classify_singularities(arm, q)
print("singular:", report.singular, "sigma_min", round(report.sigma_min, 4))
