"""vservo: visual servoing of robot arms with an eye-in-hand camera.

The public API is small; see the README for a tour:

* :func:`load_robot` (``"rv-m1"``, ``"puma560"``, ``"free-camera"`` or a robot TOML file),
* :func:`load_scenario` (``"thesis-pose1"``, ``"thesis-pose2"`` or a scenario TOML file).

Conventions (frames, units, twist order) are in ``docs/conventions.md``.
Importing this package computes nothing and loads neither OpenCV nor matplotlib.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

__all__ = ["__version__", "load_robot", "load_scenario"]

if TYPE_CHECKING:
    from vservo.robots import load_robot
    from vservo.scenario import load_scenario


def __getattr__(name: str) -> Any:
    # Lazy so that `import vservo` stays cheap (no scipy, no OpenCV).
    if name == "load_robot":
        from vservo.robots import load_robot

        return load_robot
    if name == "load_scenario":
        from vservo.scenario import load_scenario

        return load_scenario
    raise AttributeError(f"module 'vservo' has no attribute {name!r}")
