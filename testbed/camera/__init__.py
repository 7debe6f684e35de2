"""Overhead camera: camera model, renderer, image effects, timing and camera sources.

Public names (imported lazily, so ``testbed --help`` stays fast):

* :class:`CameraModel` - pinhole + OpenCV distortion, pose above the arena, view checks.
* :class:`SyntheticCamera`, :func:`camera_from_settings` - the rendered camera with effects and timing.
* :class:`Frame`, :class:`FrameTruth` - what a camera delivers, and the ground truth kept apart.
* :class:`Effects`, :class:`TimingModel`, :class:`Scene`, :class:`Landmark`, :class:`RobotBody`.
* Camera sources with one interface: :class:`SyntheticSource`, :class:`VideoCaptureSource`,
  :class:`RecordedVideoSource`, and :class:`VideoRecorder` to record for replay.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "CameraModel": "testbed.camera.model",
    "ViewError": "testbed.camera.model",
    "SyntheticCamera": "testbed.camera.synthetic",
    "camera_from_settings": "testbed.camera.synthetic",
    "SETTINGS_KEYS": "testbed.camera.synthetic",
    "Frame": "testbed.camera.frame",
    "FrameTruth": "testbed.camera.frame",
    "Effects": "testbed.camera.effects",
    "TimingModel": "testbed.camera.timing",
    "Exposure": "testbed.camera.timing",
    "FrameSchedule": "testbed.camera.timing",
    "Scene": "testbed.camera.scene",
    "Landmark": "testbed.camera.scene",
    "RobotBody": "testbed.camera.scene",
    "default_landmarks": "testbed.camera.scene",
    "Renderer": "testbed.camera.render",
    "CameraSource": "testbed.camera.sources",
    "SyntheticSource": "testbed.camera.sources",
    "VideoCaptureSource": "testbed.camera.sources",
    "RecordedVideoSource": "testbed.camera.sources",
    "VideoRecorder": "testbed.camera.sources",
    "RawRecorder": "testbed.camera.sources",
    "FrameFolderSource": "testbed.camera.sources",
    "open_recording": "testbed.camera.sources",
    "CameraOpenError": "testbed.camera.sources",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'testbed.camera' has no attribute {name!r}")
