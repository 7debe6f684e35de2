"""Vision: marker design, localiser, tracking and calibration."""
