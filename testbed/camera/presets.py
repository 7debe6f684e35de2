"""Named synthetic cameras: cheap USB webcams in a dim lab (docs/camera.md), as camera settings
(:func:`testbed.camera.synthetic.camera_from_settings`). Kept apart from the renderer so that a
scenario can name one without importing it."""

#: Named cameras (``preset``): cheap USB webcams in a dim lab (docs/camera.md). "webcam-vga":
#: 640x480, barrel distortion, 5 deg of tilt, a little focus blur, 60 % of the nominal light
#: (white at 150 of 255 grey levels with a little more noise: a lower signal-to-noise ratio),
#: MJPEG at quality 80, a grey robot top. "webcam-720p-hard": the localiser's hard case at
#: 1280x720 (k1 -0.25, 20 deg, blur 1.5 px, 40 % light, JPEG 70).
PRESETS: dict[str, dict] = {
    "webcam-vga": {"width": 640, "height": 480, "distortion": [-0.12, 0.03, 0.0, 0.0, 0.0],
                   "height_above_floor": 1.5, "tilt_deg": 5.0, "psf_sigma": 0.9, "white_level": 150.0,
                   "noise": 3.0, "jpeg_quality": 80, "illumination_gradient": [0.3, -0.2], "vignetting": 0.35,
                   "top_reflectance": 0.4},
    "webcam-720p-hard": {"width": 1280, "height": 720, "distortion": [-0.25, 0.06, 0.0, 0.0, 0.0],
                         "height_above_floor": 1.7, "tilt_deg": 20.0, "psf_sigma": 1.5, "white_level": 100.0,
                         "noise": 3.0, "jpeg_quality": 70, "illumination_gradient": [0.3, -0.2],
                         "vignetting": 0.35, "top_reflectance": 0.4},
}
