"""Vision: render, detect, pose, calibrate (OpenCV lives here, and only here).

Modules, each imported on demand (importing this package loads neither OpenCV nor scipy):

* :mod:`vservo.vision.pose`: pose of a target from point correspondences (PnP, thesis
  Appendix F), with the planar two-fold ambiguity made explicit;
* :mod:`vservo.vision.render`: the image the camera sees of a scenario's target (and of a
  checkerboard), through the lens distortion, with optional noise, blur and brightness change;
* :mod:`vservo.vision.detect`: the four coloured circles, found by colour masks and a circular
  Hough transform (thesis Appendix E), with sub-pixel centres;
* :mod:`vservo.vision.calibrate`: camera calibration (Zhang's method) from checkerboard images;
* :mod:`vservo.vision.handeye`: hand-eye calibration (Tsai-Lenz and the other classic methods);

Pixels are (N, 2) rows (u, v) in distorted image coordinates, object points (N, 3) rows in
metres; see ``docs/conventions.md`` and ``docs/vision.md``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

__all__ = ["PoseEstimate", "estimate_pose", "pose_from_image"]

if TYPE_CHECKING:
    from vservo.vision.pose import PoseEstimate, estimate_pose, pose_from_image


def __getattr__(name: str) -> Any:
    # Lazy: `import vservo.vision` must not load OpenCV.
    if name in ("PoseEstimate", "estimate_pose", "pose_from_image"):
        from vservo.vision import pose

        return getattr(pose, name)
    raise AttributeError(f"module 'vservo.vision' has no attribute {name!r}")
