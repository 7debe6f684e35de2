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
    """Replay a recorded video with its timestamps (``replay`` True: a consumer should take every
    frame, in order, rather than only the newest).

    Args:
        path: the video file; its timestamps are read from ``<path>.timestamps.csv`` (or
            ``timestamps``). Without a timestamps file, frame k is stamped k / fps with zero latency.
        clock: if given, ``read`` sleeps until each frame's ``t_ready`` (real-time replay on a
            WallClock, instant on a VirtualClock); None returns frames as fast as they decode.
        grey: deliver grey frames.
    """

    replay = True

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
        # read() runs on the loop's camera thread and close() on the loop's own: FFmpeg aborts the
        # process if a capture is released while it decodes, so the two take turns.
        import threading

        self._lock = threading.Lock()

    def read(self) -> Frame | None:
        with self._lock:
            if self._cap is None:
                return None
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
        with self._lock:
            if self._cap is not None:
                self._cap.release()
                self._cap = None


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


# ----------------------------------------------------------------------------- raw recordings
#: Lossless codec of raw recordings (FFmpeg's FFV1 in Matroska), when this OpenCV can write it;
#: else the frames go to a folder of PNG files. Both keep every pixel, so a replay gives the
#: localiser exactly the images the recording run saw.
RAW_FOURCC = "FFV1"
RAW_VIDEO_NAME = "camera.mkv"
RAW_FOLDER_NAME = "camera"


_LOSSLESS: dict = {}


def lossless_video_available() -> bool:
    """Whether this OpenCV writes :data:`RAW_FOURCC` video that decodes to the very pixels written
    (checked once per process on a small noisy clip: a missing codec may silently fall back to a
    lossy one)."""
    if RAW_FOURCC in _LOSSLESS:
        return _LOSSLESS[RAW_FOURCC]
    import tempfile

    import cv2

    ok = False
    probe = np.random.default_rng(0).integers(0, 256, (2, 32, 48), dtype=np.uint8)
    with tempfile.TemporaryDirectory(prefix="testbed-codec-") as tmp:
        path = str(Path(tmp) / ("probe" + Path(RAW_VIDEO_NAME).suffix))
        try:
            writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*RAW_FOURCC), 30.0, (48, 32), False)
            if writer.isOpened():
                for image in probe:
                    writer.write(image)
                writer.release()
                cap = cv2.VideoCapture(path)
                got = [cap.read()[1] for _ in probe]
                cap.release()
                ok = all(g is not None and np.array_equal(g if g.ndim == 2 else g[:, :, 0], p)
                         for g, p in zip(got, probe))
            else:
                writer.release()
        except cv2.error:
            ok = False
    _LOSSLESS[RAW_FOURCC] = ok
    return ok


class RawRecorder(_ContextMixin):
    """Write the raw camera frames of a run losslessly, with each frame's timestamps beside them,
    for replay with ``testbed run --camera RECORDING`` (:func:`open_recording`).

    ``folder/camera.mkv`` (FFV1, lossless) and ``folder/camera.mkv.timestamps.csv``; or, where
    OpenCV has no FFV1 writer, ``folder/camera/frame-000000.png ...`` and
    ``folder/camera/timestamps.csv``. Frames are encoded on a worker thread (OpenCV releases the
    interpreter while it encodes), so the loop is held up only by the copy of each image.
    Sizes: a noisy 1280x720 grey frame takes about 0.4 MB either way (12 MB per second at 30 fps).
    """

    def __init__(self, folder: str | Path, width: int, height: int, fps: float = 30.0) -> None:
        import queue
        import threading

        import cv2

        self._cv2 = cv2
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        self.size = (int(width), int(height))
        self._writer = None
        video = folder / RAW_VIDEO_NAME
        writer = None
        if lossless_video_available():
            writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*RAW_FOURCC), float(fps), self.size, False)
        if writer is not None and writer.isOpened():
            self._writer, self.path = writer, video
            stamps = timestamps_path(video)
        else:
            if writer is not None:
                writer.release()
            video.unlink(missing_ok=True)
            self.path = folder / RAW_FOLDER_NAME
            self.path.mkdir(exist_ok=True)
            stamps = self.path / "timestamps.csv"
        self._times = open(stamps, "w", newline="")
        self._csv = csv.writer(self._times)
        self._csv.writerow(["index", "t_exposure", "t_ready", "exposure"])
        self._queue: queue.Queue = queue.Queue(maxsize=64)
        self.error: BaseException | None = None
        self.frames = 0
        self._thread = threading.Thread(target=self._drain, name="recorder", daemon=True)
        self._thread.start()

    def write(self, image: np.ndarray, index: int, t_exposure: float, t_ready: float, exposure: float = 0.0) -> None:
        """Record one frame (H, W) grey or (H, W, 3) BGR uint8 and its times (s)."""
        if self.error is not None:
            raise CameraOpenError(f"recording to {self.path} failed: {self.error}")
        if (image.shape[1], image.shape[0]) != self.size:
            raise CameraOpenError(f"frame {index} is {image.shape[1]}x{image.shape[0]}, the recording "
                                  f"{self.size[0]}x{self.size[1]}")
        self._queue.put((np.array(image, copy=True), int(index)))
        self._csv.writerow([int(index), repr(float(t_exposure)), repr(float(t_ready)), repr(float(exposure))])
        self.frames += 1

    def _drain(self) -> None:
        cv2 = self._cv2
        while True:
            item = self._queue.get()
            if item is None:
                return
            image, index = item
            if self.error is not None:
                continue
            try:
                grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
                if self._writer is not None:
                    self._writer.write(grey)
                elif not cv2.imwrite(str(self.path / f"frame-{index:06d}.png"), grey,
                                     [cv2.IMWRITE_PNG_COMPRESSION, 1]):
                    raise OSError("cannot write a PNG file (disk full?)")
            except BaseException as error:  # reported by the next write() or by close()
                self.error = error

    def close(self) -> None:
        if self._thread.is_alive():
            self._queue.put(None)
            self._thread.join()
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        if not self._times.closed:
            self._times.close()
        if self.error is not None:
            raise CameraOpenError(f"recording to {self.path} failed: {self.error}")


class FrameFolderSource(_ContextMixin):
    """Replay a folder of frames (``frame-000000.png`` ...) with its ``timestamps.csv``, as
    :class:`RawRecorder` writes them where OpenCV has no lossless video writer. Same
    arguments and behaviour as :class:`RecordedVideoSource`."""

    replay = True

    def __init__(self, folder: str | Path, clock=None, grey: bool = True) -> None:
        import cv2

        self._cv2 = cv2
        self.path = Path(folder)
        stamps = self.path / "timestamps.csv"
        if not stamps.is_file():
            raise CameraOpenError(f"{self.path} has no timestamps.csv: give a recording folder written by "
                                  "--record, or a video file")
        self._stamps = _read_timestamps(stamps)
        self.clock = clock
        self.grey = grey
        first = self._image(0) if self._stamps else None
        self.height, self.width = first.shape[:2] if first is not None else (0, 0)
        self.fps = 30.0
        self._k = 0

    def _image(self, k: int) -> np.ndarray:
        index = self._stamps[k][0]
        path = self.path / f"frame-{index:06d}.png"
        image = self._cv2.imread(str(path), self._cv2.IMREAD_GRAYSCALE if self.grey else self._cv2.IMREAD_COLOR)
        if image is None:
            raise CameraOpenError(f"{path} is missing or unreadable; the recording is incomplete")
        return image

    def read(self) -> Frame | None:
        if self._k >= len(self._stamps):
            return None
        index, t_exposure, t_ready, exposure = self._stamps[self._k]
        image = self._image(self._k)
        self._k += 1
        if self.clock is not None:
            self.clock.sleep_until(t_ready)
        return Frame(image, t_exposure, t_ready, index, exposure)

    def close(self) -> None:
        pass


def recording_in(path: str | Path) -> Path | None:
    """The recording a path names: a video file, a frame folder, or a run folder holding either
    (``camera.mkv`` or ``camera/``); None if it names none."""
    path = Path(path)
    if path.is_file():
        return path
    if path.is_dir():
        if (path / "timestamps.csv").is_file():
            return path
        for inner in (path / RAW_VIDEO_NAME, path / RAW_FOLDER_NAME):
            if inner.exists():
                return recording_in(inner)
    return None


def open_recording(path: str | Path, clock=None, grey: bool = True):
    """A source replaying the recording at ``path`` (see :func:`recording_in`)."""
    found = recording_in(path)
    if found is None:
        raise CameraOpenError(f"{path} is not a recording: give a video file, a folder with timestamps.csv, "
                              "or a run folder recorded with --record")
    if found.is_dir():
        return FrameFolderSource(found, clock=clock, grey=grey)
    return RecordedVideoSource(found, clock=clock, grey=grey)


def looks_like_a_file(source: str) -> bool:
    """Whether a --camera argument names a file or folder rather than a device: it has a folder
    part or a file extension (a camera is an index, /dev/videoN or a URL)."""
    if source.isdigit() or "://" in source or source.startswith("/dev/"):
        return False
    return bool(Path(source).suffix) or "/" in source or Path(source).exists()
