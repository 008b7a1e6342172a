"""Images in the loop: simulations whose measurements are rendered images run through detection."""

from __future__ import annotations

import dataclasses

import pytest

from vservo.scenario import load_scenario
from vservo.sim import get_measure, simulate_scenario
from vservo.sim.rendered import make_measure_rendered, measure_rendered
from vservo.sim.result import Status
from vservo.vision.render import RenderOptions

#: The rendered run's final pixel error may exceed the ideal run's by this much (px). IBVS
#: closes the loop on the image, so only the detector's noise remains; NMT is open-loop: its
#: final error is the pose error of the one image it plans from (0.09 px noise-free, 0.08 to
#: 0.3 px with 2 grey levels of sensor noise over seeds).
FINAL_ERROR_MARGIN_PX = {"ibvs": 0.1, "nmt": 0.5}


def _rendered(name: str):
    sc = load_scenario(name)
    return sc, dataclasses.replace(sc, sim=dataclasses.replace(sc.sim, vision="rendered"))


def test_rendered_is_registered() -> None:
    assert get_measure("rendered") is measure_rendered


@pytest.mark.parametrize("controller", ["ibvs", "nmt"])
def test_thesis_pose1_converges_with_rendered_vision(controller: str) -> None:
    ideal_sc, rendered_sc = _rendered("thesis-pose1")
    ideal = simulate_scenario(ideal_sc, controller)
    rendered = simulate_scenario(rendered_sc, controller)
    assert rendered.status is Status.CONVERGED, rendered.message
    assert (
        rendered.final_pixel_error_px
        < ideal.final_pixel_error_px + FINAL_ERROR_MARGIN_PX[controller]
    )
    assert rendered.convergence_time_s == pytest.approx(ideal.convergence_time_s, rel=0.1)


def test_detection_failure_ends_the_run_as_features_lost() -> None:
    sc, _ = _rendered("thesis-pose1")
    occluded = make_measure_rendered(render_options=RenderOptions(hidden_colors=("blue",)))
    res = simulate_scenario(sc, "ibvs", measure=occluded)
    assert res.status is Status.FEATURES_LOST
    assert "blue circle not found" in res.message
