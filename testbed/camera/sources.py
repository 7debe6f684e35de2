"""Camera sources behind one interface: synthetic, a real camera (cv2.VideoCapture), a recording.

Every source has ``read() -> Frame | None`` (the next frame, or None when a recording ends),
``close()``, ``width``/``height`` and works as a context manager. A frame carries
``t_exposure`` (mid-exposure) and ``t_ready`` (when the program got it) on the clock handed to
the source, so the consumer never needs to know where frames come from.

Recordings are a video file plus a CSV of timestamps beside it (``<video>.timestamps.csv``:
``index,t_exposure,t_ready,exposure``), written by :class:`VideoRecorder`.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Callable, Protocol, runtime_checkable

import numpy as np

from testbed.camera.frame import Frame, FrameTruth
from testbed.errors import TestbedError


class CameraOpenError(TestbedError):
    """A camera device, stream or recording could not be opened or read."""


@runtime_checkable
class CameraSource(Protocol):
    """What the loop needs from any camera."""

    width: int
    height: int

    def read(self) -> Frame | None:
        """Block until the next frame is available and return it (None: no more frames)."""

    def close(self) -> None:
        """Release the device or file."""


class _ContextMixin:
    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class SyntheticSource(_ContextMixin):
    """A :class:`~testbed.camera.synthetic.SyntheticCamera` as a source.

    Args:
        camera: the synthetic camera.
        scene_state: ``scene_state(t) -> (poses (N,3), ids (N,))``, the robots' true poses at
            time t (the world must be able to answer for the exposure's start and end).
        clock: a VirtualClock or WallClock; ``read`` sleeps until the frame's ``t_ready``.

    The ground truth of the last frame read is in :attr:`last_truth` (evaluation only).
    """

    def __init__(self, camera, scene_state: Callable[[float], tuple[np.ndarray, np.ndarray]], clock) -> None:
        self.camera = camera
        self.scene_state = scene_state
        self.clock = clock
        self.width, self.height = camera.width, camera.height
        self.last_truth: FrameTruth | None = None

    def read(self) -> Frame | None:
        exposure = self.camera.next_delivered_exposure()
        poses_start, ids = self.scene_state(exposure.t_start)
        poses_end, ids_end = self.scene_state(exposure.t_end)
        if list(np.asarray(ids)) != list(np.asarray(ids_end)):
            raise ValueError("scene_state returned different robot IDs at the start and end of an exposure")
        frame, truth = self.camera.capture(exposure, poses_start, poses_end, ids)
        self.clock.sleep_until(frame.t_ready)
        self.last_truth = truth
        return frame

    def close(self) -> None:
        pass


class VideoCaptureSource(_ContextMixin):
    """A real camera (USB webcam index, device path or stream URL) through ``cv2.VideoCapture``.

    Frames are stamped when grabbed: ``t_ready`` is the clock's time right after the grab, and
    ``t_exposure = t_ready - latency`` with ``latency`` the camera's delay from mid-exposure to
    delivery (measure it with ``testbed measure-delay`` and pass it here).

    Args:
        device: camera index (0, 1, ...), a device path (``/dev/video2``) or a URL.
        clock: WallClock (or any clock with ``now()``).
        width, height, fps: requested mode (None: the device's default); the mode the device
            really delivers is checked against the request.
        latency: assumed delay from mid-exposure to delivery (s).
        grey: deliver (H, W) grey frames instead of BGR.
        fourcc: e.g. "MJPG" to ask a webcam for its compressed stream (needed for 720p at 30
            fps on many USB 2 webcams).
        backend: a ``cv2.CAP_*`` constant (default: OpenCV's choice).
        exposure: the exposure time to record in each frame (s; informative, not set on the device).
    """

    def __init__(self, device: int | str, clock, width: int | None = 1280, height: int | None = 720,
                 fps: float | None = 30.0, latency: float = 0.0, grey: bool = True,
                 fourcc: str | None = "MJPG", backend: int | None = None, exposure: float = 0.0) -> None:
        import cv2

        self._cv2 = cv2
        self.clock = clock
        self.latency = float(latency)
        self.exposure = float(exposure)
        self.grey = grey
        self.device = device
        if isinstance(device, str) and device.isdigit():
            device = int(device)
        cap = cv2.VideoCapture(device) if backend is None else cv2.VideoCapture(device, backend)
        if not cap.isOpened():
            cap.release()
            raise CameraOpenError(
                f"could not open camera {self.device!r}: check that it is connected and not in use by "
                "another program, that you may read it (on Linux: membership of the 'video' group for "
                "/dev/video*), and that the index or URL is right (on Linux `v4l2-ctl --list-devices` "
                "lists cameras)")
        if fourcc:
            cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*fourcc))
        if width:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        if height:
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        if fps:
            cap.set(cv2.CAP_PROP_FPS, fps)
        self._cap = cap
        ok, image = cap.read()
        if not ok or image is None:
            cap.release()
            raise CameraOpenError(f"camera {self.device!r} opened but delivered no frame; "
                                  "is another program using it, or is the mode unsupported?")
        self.height, self.width = image.shape[:2]
        if (width and self.width != width) or (height and self.height != height):
            cap.release()
            raise CameraOpenError(
                f"camera {self.device!r} delivers {self.width}x{self.height}, not the requested "
                f"{width}x{height}; request a mode the camera supports (`v4l2-ctl --list-formats-ext`)")
        self.fps = cap.get(cv2.CAP_PROP_FPS) or fps
        self._index = 0

    def read(self) -> Frame | None:
        ok, image = self._cap.read()
        t_ready = self.clock.now()
        if not ok or image is None:
            raise CameraOpenError(f"camera {self.device!r} stopped delivering frames: check its cable "
                                  "(unplugged?) and that no other program took it, then open it again")
        if self.grey and image.ndim == 3:
            image = self._cv2.cvtColor(image, self._cv2.COLOR_BGR2GRAY)
        frame = Frame(image, t_ready - self.latency, t_ready, self._index, self.exposure)
        self._index += 1
        return frame

    def close(self) -> None:
        self._cap.release()


def timestamps_path(video_path: str | Path) -> Path:
    """The timestamps file that goes with a recorded video."""
    video_path = Path(video_path)
    return video_path.with_name(video_path.name + ".timestamps.csv")


class VideoRecorder(_ContextMixin):
    """Write frames to a video file and their timestamps beside it, for replay.

    Args:
        path: output video; ``.avi`` with the default lossless-enough ``MJPG`` at quality 95,
            or any container/codec pair OpenCV can write (``fourcc``).
        fps: nominal frame rate stored in the file (timestamps are kept exactly in the CSV).
    """

    def __init__(self, path: str | Path, width: int, height: int, fps: float = 30.0, colour: bool = False,
                 fourcc: str = "MJPG") -> None:
        import cv2

        self._cv2 = cv2
        self.path = Path(path)
        self.colour = colour
        self._writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*fourcc), float(fps),
                                       (int(width), int(height)), True)
        if not self._writer.isOpened():
            raise CameraOpenError(f"cannot write video {self.path} with codec {fourcc!r}; "
                                  "use a .avi file with MJPG, or check that the folder exists")
        self._times = open(timestamps_path(self.path), "w", newline="")
        self._csv = csv.writer(self._times)
        self._csv.writerow(["index", "t_exposure", "t_ready", "exposure"])

    def write(self, frame: Frame) -> None:
        image = frame.image
        if image.ndim == 2:
            image = self._cv2.cvtColor(image, self._cv2.COLOR_GRAY2BGR)
        self._writer.write(image)
        self._csv.writerow([frame.index, repr(float(frame.t_exposure)), repr(float(frame.t_ready)),
                            repr(float(frame.exposure))])

    def close(self) -> None:
        self._writer.release()
        self._times.close()


class RecordedVideoSource(_ContextMixin):
    """Replay a recorded video with its timestamps.

    Args:
        path: the video file; its timestamps are read from ``<path>.timestamps.csv`` (or
            ``timestamps``). Without a timestamps file, frame k is stamped k / fps with zero latency.
        clock: if given, ``read`` sleeps until each frame's ``t_ready`` (real-time replay on a
            WallClock, instant on a VirtualClock); None returns frames as fast as they decode.
        grey: deliver grey frames.
    """

    def __init__(self, path: str | Path, clock=None, grey: bool = True, timestamps: str | Path | None = None,
                 fps: float | None = None) -> None:
        import cv2

        self._cv2 = cv2
        self.path = Path(path)
        if not self.path.exists():
            raise CameraOpenError(f"recording {self.path} does not exist; give the path of a video file")
        self._cap = cv2.VideoCapture(str(self.path))
        if not self._cap.isOpened():
            raise CameraOpenError(f"cannot read video {self.path}: not a video OpenCV can decode")
        self.clock = clock
        self.grey = grey
        self.width = int(self._cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        self.height = int(self._cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        self.fps = fps or self._cap.get(cv2.CAP_PROP_FPS) or 30.0
        ts_path = Path(timestamps) if timestamps else timestamps_path(self.path)
        self._stamps: list[tuple[int, float, float, float]] | None = None
        if ts_path.exists():
            self._stamps = _read_timestamps(ts_path)
        elif timestamps:
            raise CameraOpenError(f"timestamps file {ts_path} does not exist: put the CSV written with the "
                                  "recording beside the video, or give none to replay at the video's frame rate")
        self._k = 0

    def read(self) -> Frame | None:
        ok, image = self._cap.read()
        if not ok or image is None:
            return None
        if self._stamps is not None:
            if self._k >= len(self._stamps):
                raise CameraOpenError(f"{self.path} has more frames than its timestamps file "
                                      f"({len(self._stamps)} rows); re-record or fix the CSV")
            index, t_exposure, t_ready, exposure = self._stamps[self._k]
        else:
            index, t_exposure, exposure = self._k, self._k / self.fps, 0.0
            t_ready = t_exposure
        self._k += 1
        if self.grey and image.ndim == 3:
            image = self._cv2.cvtColor(image, self._cv2.COLOR_BGR2GRAY)
        if self.clock is not None:
            self.clock.sleep_until(t_ready)
        return Frame(image, t_exposure, t_ready, index, exposure)

    def close(self) -> None:
        self._cap.release()


def _read_timestamps(path: Path) -> list[tuple[int, float, float, float]]:
    rows = []
    with open(path, newline="") as handle:
        reader = csv.DictReader(handle)
        need = {"index", "t_exposure", "t_ready"}
        if reader.fieldnames is None or not need <= set(reader.fieldnames):
            raise CameraOpenError(f"{path}: the timestamps file needs the columns index, t_exposure, "
                                  f"t_ready (and optional exposure); found {reader.fieldnames}")
        for line, row in enumerate(reader, start=2):
            try:
                rows.append((int(row["index"]), float(row["t_exposure"]), float(row["t_ready"]),
                             float(row.get("exposure") or 0.0)))
            except (TypeError, ValueError):
                raise CameraOpenError(f"{path} line {line}: not a number in {row}") from None
    return rows
