import pytest

from testbed.camera import camera_from_settings
from testbed.camera.synthetic import PRESETS
from testbed.errors import ConfigurationError


def test_webcam_preset_sets_the_camera_and_given_settings_override_it():
    cam = camera_from_settings({"preset": "webcam-vga"})
    preset = PRESETS["webcam-vga"]
    assert (cam.model.width, cam.model.height) == (640, 480)
    assert cam.effects.psf_sigma == preset["psf_sigma"]
    assert cam.effects.jpeg_quality == preset["jpeg_quality"]
    assert cam.scene.body.top_reflectance == preset["top_reflectance"]
    cam = camera_from_settings({"preset": "webcam-vga", "psf_sigma": 0.3, "top_reflectance": 0.45})
    assert cam.effects.psf_sigma == 0.3 and cam.scene.body.top_reflectance == 0.45
    frame, _ = cam.snapshot([], [], t=0.0)
    assert frame.image.shape[:2] == (480, 640)


def test_default_camera_is_unchanged_by_the_presets():
    cam = camera_from_settings({})
    assert (cam.model.width, cam.model.height) == (1280, 720)
    assert cam.scene.body.top_reflectance == 0.30


def test_bad_preset_and_reflectance_refused():
    with pytest.raises(ConfigurationError, match="'preset' must be one of"):
        camera_from_settings({"preset": "webcam-4k"})
    with pytest.raises(ConfigurationError, match="'top_reflectance' must be a reflectance in"):
        camera_from_settings({"top_reflectance": 1.5})


@pytest.mark.parametrize("name", ["webcam-vga", "webcam-720p-hard"])
def test_the_closed_loop_runs_with_a_webcam_preset(name):
    # the loop's synthetic camera takes the preset (640x480, or the localiser's hard 720p case);
    # every robot is found in every frame, within a millimetre of the truth
    import numpy as np

    from testbed.loop.scenario import load_scenario
    from testbed.loop.session import emulate

    s = load_scenario("paper-static").with_overrides({"camera.preset": name, "duration": 3.0})
    assert (s.camera.width, s.camera.height) == (PRESETS[name]["width"], PRESETS[name]["height"])
    log = emulate(s, None, vision="localiser", robots="emulated", figures=False).log
    detections, truth = log.table("detections"), log.table("truth")
    n = s.robots.count
    seen = detections[:, 4::4][:, :n]
    assert len(detections) > 80 and seen.all()
    nearest = np.abs(truth[:, 0][None, :] - detections[:, 1][:, None]).argmin(axis=1)
    error = np.hypot(detections[:, 5::4][:, :n] - truth[nearest, 1::3][:, :n],
                     detections[:, 6::4][:, :n] - truth[nearest, 2::3][:, :n])
    assert np.median(error) < 0.5e-3 and error.max() < 2e-3
