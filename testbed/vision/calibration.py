"""Camera calibration for the localiser: floor homography, intrinsics, marker height; file formats.

A :class:`Calibration` holds

* ``camera_matrix`` K (3,3) and ``distortion`` (5,) (OpenCV's k1, k2, p1, p2, k3): from a
  circle-grid calibration, given by the user, or estimated from the floor homography (then the
  distortion is zero and the principal point is the image centre);
* ``image_to_floor`` (3,3): the homography from undistorted pixels (K times normalised
  coordinates) to arena-frame floor coordinates (m);
* ``marker_height`` (m): height of the robot-marker plane above the floor.

From these it derives the homography of any plane parallel to the floor (the marker plane), so
a robot's position is where its marker's plane meets the vertical through the marker centre:
the parallax of the raised marker is removed exactly rather than approximated.

Files: JSON (``.json``) and OpenCV FileStorage YAML (``.yaml``/``.yml``), with the same content;
:func:`save_calibration` and :func:`load_calibration` pick the format from the extension.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field

import numpy as np

from testbed.errors import ConfigurationError, TestbedError
from testbed.vision import geometry
from testbed.vision.markers import ROBOT_MARKER_HEIGHT

#: The output gammas a camera may have (Calibration.gamma), and the one of the sRGB frames that
#: webcams deliver (``testbed calibrate``'s default for a frame from a file or a camera).
GAMMA_RANGE = (0.2, 5.0)
SRGB_GAMMA = 2.2

FORMAT_NAME = "testbed-calibration"
FORMAT_VERSION = 1


class CalibrationError(TestbedError):
    """A calibration could not be made or read; the message says what to fix."""


#: Least height of a triangle of landmarks over its longest side, relative to the layout's
#: size, for the three to count as off one line.
MIN_TRIANGLE_HEIGHT = 0.05


@dataclass
class LandmarkResidual:
    """One landmark used by the floor calibration (arena m, image px, error mm)."""

    landmark_id: int
    x: float
    y: float
    u: float
    v: float
    error_mm: float
    inlier: bool = True


@dataclass
class Calibration:
    """Everything the localiser needs to turn pixels into arena coordinates.

    Attributes:
        image_width, image_height: image size (px) the calibration is valid for.
        camera_matrix: K (3,3) px.
        distortion: (5,) OpenCV distortion coefficients.
        image_to_floor: (3,3) homography, undistorted px -> floor (m), arena frame.
        marker_height: robot-marker plane height above the floor (m).
        intrinsics_source: "calibrated", "given" or "estimated".
        landmarks: the landmarks of the floor fit with their errors.
        max_error_mm: the threshold the fit was checked against.
        note: free text (where the calibration came from).
        gamma: the camera's output gamma (grey = 255 (light / 255) ** (1 / gamma)): 1 for linear
            frames (the synthetic camera's default), about 2.2 for a webcam's sRGB frames. The
            localiser's compiled measurement locates a marker's outer edge and reads its heading
            on grey values linearised by it (:func:`testbed.vision.marker_measurement.tone_table`;
            the NumPy reference, ``bias_correction=False``, reads them as they are).
    """

    image_width: int
    image_height: int
    camera_matrix: np.ndarray
    distortion: np.ndarray
    image_to_floor: np.ndarray | None
    marker_height: float = ROBOT_MARKER_HEIGHT
    intrinsics_source: str = "given"
    landmarks: list[LandmarkResidual] = field(default_factory=list)
    max_error_mm: float = float("nan")
    note: str = ""
    gamma: float = 1.0

    def __post_init__(self) -> None:
        self.camera_matrix = np.asarray(self.camera_matrix, dtype=float).reshape(3, 3)
        self.distortion = np.asarray(self.distortion, dtype=float).reshape(-1)
        if self.distortion.size < 5:
            self.distortion = np.concatenate([self.distortion, np.zeros(5 - self.distortion.size)])
        self.distortion = self.distortion[:5]
        if self.image_to_floor is not None:
            self.image_to_floor = np.asarray(self.image_to_floor, dtype=float).reshape(3, 3)
        self._k_inv = np.linalg.inv(self.camera_matrix)
        self._planes: dict[float, tuple[np.ndarray, np.ndarray]] = {}

    # ------------------------------------------------------------------ derived geometry
    @property
    def has_floor(self) -> bool:
        return self.image_to_floor is not None

    @property
    def rms_error_mm(self) -> float:
        errors = [lm.error_mm for lm in self.landmarks if lm.inlier]
        return float(np.sqrt(np.mean(np.square(errors)))) if errors else float("nan")

    @property
    def unchecked_landmarks(self) -> list[int]:
        """IDs of the landmarks (inliers) without which no four of the others are in general
        position (:func:`geometry.general_quad`): the fit follows them wherever they are, so
        their errors do not show in the residuals (all of them with 4 landmarks; of 5 in the
        default layout's two rows of three, the two of the shorter row)."""
        used = [lm for lm in self.landmarks if lm.inlier]
        if len(used) <= 4:
            return [lm.landmark_id for lm in used]
        floor = np.array([(lm.x, lm.y) for lm in used])
        keep = np.ones(len(used), bool)
        out = []
        for i, lm in enumerate(used):
            keep[i] = False
            if geometry.general_quad(floor[keep], MIN_TRIANGLE_HEIGHT) is None:
                out.append(lm.landmark_id)
            keep[i] = True
        return out

    @property
    def expected_error_mm(self) -> float:
        """The floor error to expect away from the landmarks (mm): the landmarks' RMS residual
        scaled by sqrt(2n / (2n - 8)) for the homography's 8 parameters, which take 8 of the 2n
        residual coordinates of n landmarks (the residuals of 6 landmarks show only 58 % of the
        error of their centres, of 5 only 45 %); nan where the error is unchecked: with 4
        landmarks or fewer, where the fit passes through all of them, and where some landmark's
        error does not show in the residuals (:attr:`unchecked_landmarks`; on the independent
        frames a 640x480 calibration from such five, under blur, reported 0.04 mm and was
        1.2 mm off: one of those two landmarks was read a pixel off)."""
        errors = [lm.error_mm for lm in self.landmarks if lm.inlier]
        n = len(errors)
        if n <= 4 or self.unchecked_landmarks:
            return float("nan")
        return float(np.sqrt(np.mean(np.square(errors)) * (2 * n) / (2 * n - 8)))

    @property
    def error_bound_mm(self) -> float:
        """An upper bound of :attr:`expected_error_mm` at 95 % confidence (mm): the landmarks'
        residuals leave 2n - 8 degrees of freedom, too few for their RMS to say much (with 5
        landmarks the expected error is the true one to within a factor of 4.4 only at that
        confidence; with 6, 2.4); the factor is sqrt(dof / the chi-square distribution's 5 %
        quantile). Over 1,265 checked calibrations of the independent frames (16 conditions, 100
        scenes each) the true floor error was above it in 3.4 %; at 1080p in 14 %, where the
        true errors are a few hundredths of a mm (at most 0.07). NaN where unchecked."""
        n = sum(1 for lm in self.landmarks if lm.inlier)
        if n <= 4 or self.unchecked_landmarks:
            return float("nan")
        dof = 2 * n - 8
        return self.expected_error_mm * math.sqrt(dof / chi_square_quantile(0.05, dof))

    def _floor_to_normalised(self) -> tuple[np.ndarray, np.ndarray]:
        """Floor -> normalised homography scaled so its columns 1, 2 are ~unit; and r3 (3,)."""
        if self.image_to_floor is None:
            raise CalibrationError("this calibration has intrinsics only; run `testbed calibrate` "
                                   "with the landmarks in view to add the floor homography")
        m = self._k_inv @ np.linalg.inv(self.image_to_floor)
        rotation, _ = geometry.pose_from_homography(m)
        scale = 2.0 / (np.linalg.norm(m[:, 0]) + np.linalg.norm(m[:, 1]))
        if m[2, 2] * scale < 0:
            scale = -scale
        return m * scale, rotation[:, 2]

    def plane_to_normalised(self, z: float) -> np.ndarray:
        """Homography (3,3): points (x, y) m of the horizontal plane at height z -> normalised coordinates.

        The floor homography with its third column moved along the floor normal, z r3 (the
        camera rotation's third column): exact for a pinhole camera and equal to the floor
        homography at z = 0.
        """
        key = round(float(z), 9)
        if key not in self._planes:
            m, r3 = self._floor_to_normalised()
            hz = m.copy()
            hz[:, 2] = hz[:, 2] + z * r3
            self._planes[key] = (hz, np.linalg.inv(hz))
        return self._planes[key][0]

    def normalised_to_plane(self, z: float) -> np.ndarray:
        """Inverse of :meth:`plane_to_normalised`."""
        self.plane_to_normalised(z)
        return self._planes[round(float(z), 9)][1]

    def camera_centre(self) -> np.ndarray:
        """Camera centre (3,) in the arena frame (m), from the floor homography."""
        m, _ = self._floor_to_normalised()
        rotation, t = geometry.pose_from_homography(m)
        return -rotation.T @ t

    def undistort(self, pixels: np.ndarray) -> np.ndarray:
        """Normalised coordinates (..., 2) of distorted pixels (..., 2)."""
        return geometry.undistort(pixels, self.camera_matrix, self.distortion)

    def distort(self, normalised: np.ndarray) -> np.ndarray:
        """Pixels (..., 2) of normalised coordinates (..., 2)."""
        return geometry.distort(normalised, self.camera_matrix, self.distortion)

    def pixels_to_plane(self, pixels: np.ndarray, z: float = 0.0) -> np.ndarray:
        """Arena points (..., 2) m on the plane at height z seen at pixels (..., 2)."""
        return geometry.undistort_and_map(pixels, self.camera_matrix, self.distortion, self.normalised_to_plane(z))

    def plane_to_pixels(self, points: np.ndarray, z: float = 0.0) -> np.ndarray:
        """Pixels (..., 2) of arena points (..., 2) m on the plane at height z."""
        return self.distort(geometry.apply_homography(self.plane_to_normalised(z), points))

    def metres_per_pixel(self, z: float = 0.0) -> float:
        """Size on the plane at height z of one pixel at the image centre (m)."""
        c = np.array([[(self.image_width - 1) / 2, (self.image_height - 1) / 2]])
        p = self.pixels_to_plane(np.vstack([c, c + [1.0, 0.0]]), z)
        return float(np.linalg.norm(p[1] - p[0]))

    def check_image(self, shape: tuple[int, ...]) -> None:
        h, w = shape[:2]
        if (w, h) != (self.image_width, self.image_height):
            raise CalibrationError(
                f"the image is {w}x{h} px but the calibration is for {self.image_width}x"
                f"{self.image_height} px; calibrate this camera mode (`testbed calibrate`) or set "
                "the camera to the calibrated size")

    # ------------------------------------------------------------------ serialisation
    def to_dict(self) -> dict:
        return {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "image_size": [self.image_width, self.image_height],
            "camera_matrix": self.camera_matrix.tolist(),
            "distortion": self.distortion.tolist(),
            "intrinsics_source": self.intrinsics_source,
            "image_to_floor": None if self.image_to_floor is None else self.image_to_floor.tolist(),
            "marker_height_m": self.marker_height,
            "landmarks": [
                {"id": lm.landmark_id, "x_m": lm.x, "y_m": lm.y, "u_px": lm.u, "v_px": lm.v,
                 "error_mm": lm.error_mm, "inlier": lm.inlier} for lm in self.landmarks],
            "rms_error_mm": _finite_or_none(self.rms_error_mm),
            "expected_error_mm": _finite_or_none(self.expected_error_mm),
            "error_bound_95_mm": _finite_or_none(self.error_bound_mm),
            "max_error_threshold_mm": _finite_or_none(self.max_error_mm),
            "gamma": self.gamma,
            "note": self.note,
        }

    @classmethod
    def from_dict(cls, data: dict, source: str = "calibration") -> "Calibration":
        if data.get("format") != FORMAT_NAME:
            raise CalibrationError(f"{source} is not a testbed calibration (no \"format\": "
                                   f"\"{FORMAT_NAME}\"); make one with `testbed calibrate`")
        try:
            w, h = data["image_size"]
            if len(data["distortion"]) not in (4, 5, 8, 12, 14):
                raise CalibrationError(f"{source}: 'distortion' has {len(data['distortion'])} coefficients; OpenCV "
                                       "takes 4, 5, 8, 12 or 14 (k1 k2 p1 p2 [k3 ...]); recreate it with "
                                       "`testbed calibrate`")
            landmarks = [LandmarkResidual(int(d["id"]), float(d["x_m"]), float(d["y_m"]), float(d["u_px"]),
                                          float(d["v_px"]), float(d["error_mm"]), bool(d.get("inlier", True)))
                         for d in data.get("landmarks", [])]
            h_floor = data.get("image_to_floor")
            return cls(int(w), int(h), np.array(data["camera_matrix"], float), np.array(data["distortion"], float),
                       None if h_floor is None else np.array(h_floor, float),
                       float(data.get("marker_height_m", ROBOT_MARKER_HEIGHT)),
                       str(data.get("intrinsics_source", "given")), landmarks,
                       float(data.get("max_error_threshold_mm") or float("nan")), str(data.get("note", "")),
                       float(data.get("gamma", 1.0)))
        except (KeyError, TypeError, ValueError, IndexError, AttributeError, OverflowError,
                np.linalg.LinAlgError) as error:
            if isinstance(error, CalibrationError):
                raise
            raise CalibrationError(f"{source} is damaged or incomplete ({error!r}); "
                                   "recreate it with `testbed calibrate`") from None


def chi_square_quantile(p: float, dof: int) -> float:
    """The ``p`` quantile of the chi-square distribution of an even number ``dof`` of degrees of
    freedom, by bisection of its closed-form CDF, 1 - exp(-x/2) sum_{k < dof/2} (x/2)^k / k!."""
    if dof <= 0 or dof % 2 or not 0.0 < p < 1.0:
        raise ValueError(f"chi_square_quantile needs an even dof > 0 and 0 < p < 1, not dof={dof}, p={p}")

    def cdf(x):
        term, total = 1.0, 1.0
        for k in range(1, dof // 2):
            term *= 0.5 * x / k
            total += term
        return 1.0 - math.exp(-0.5 * x) * total

    lo, hi = 0.0, 10.0 * dof + 100.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if cdf(mid) < p:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _finite_or_none(value: float):
    return value if value is not None and math.isfinite(value) else None


def save_calibration(calibration: Calibration, path: str) -> None:
    """Write ``calibration`` as JSON or, for .yaml/.yml, OpenCV FileStorage YAML."""
    ext = os.path.splitext(path)[1].lower()
    directory = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(directory):
        raise ConfigurationError(f"cannot write {path}: directory {directory} does not exist; create it first")
    if ext == ".json":
        tmp = path + ".tmp"
        with open(tmp, "w", encoding="utf-8") as handle:
            json.dump(calibration.to_dict(), handle, indent=2)
            handle.write("\n")
        os.replace(tmp, path)
    elif ext in (".yaml", ".yml"):
        _save_yaml(calibration, path)
    else:
        raise ConfigurationError(f"calibration file {path}: use the extension .json, .yaml or .yml")


def load_calibration(path: str) -> Calibration:
    """Read a calibration written by :func:`save_calibration` (format from the extension)."""
    if not os.path.isfile(path):
        raise CalibrationError(f"calibration file {path} does not exist; make one with "
                               "`testbed calibrate --image FRAME --landmarks LAYOUT --out calib/NAME.json`"
                               " or use the shipped calib/synthetic.json")
    ext = os.path.splitext(path)[1].lower()
    if ext in (".yaml", ".yml"):
        return _load_yaml(path)
    try:
        with open(path, encoding="utf-8") as handle:
            data = json.load(handle)
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise CalibrationError(f"{path} is not valid JSON ({error}); recreate it with `testbed calibrate`") from None
    except OSError as error:
        raise CalibrationError(f"{path} cannot be read ({error.strerror}); check the path and permissions") from None
    if not isinstance(data, dict):
        raise CalibrationError(f"{path} holds a JSON {type(data).__name__}, not a calibration object; "
                               "recreate it with `testbed calibrate`")
    return check_calibration(Calibration.from_dict(data, path), path)


def check_calibration(calibration: "Calibration", source: str) -> "Calibration":
    """Refuse a loaded calibration whose numbers cannot describe a camera (one line, with the fix)."""
    fix = "recreate it with `testbed calibrate`"
    c = calibration
    if not (c.image_width >= 1 and c.image_height >= 1):
        raise CalibrationError(f"{source}: image size {c.image_width}x{c.image_height} px is empty; {fix}")
    k = c.camera_matrix
    if not np.all(np.isfinite(k)) or not abs(np.linalg.det(k)) > 1e-12 or not (k[0, 0] > 0 and k[1, 1] > 0):
        raise CalibrationError(f"{source}: the camera matrix is singular, not finite or has a focal length <= 0; {fix}")
    if not np.all(np.isfinite(c.distortion)):
        raise CalibrationError(f"{source}: the distortion coefficients are not finite; {fix}")
    h = c.image_to_floor
    if h is not None:
        scale = float(np.abs(h).max()) if np.all(np.isfinite(h)) else 0.0
        if not scale > 0 or not abs(np.linalg.det(h / scale)) > 1e-12:
            raise CalibrationError(f"{source}: the floor homography (image_to_floor) is singular or not finite; {fix}")
    low, high = GAMMA_RANGE
    if not low <= c.gamma <= high:
        raise CalibrationError(f"{source}: gamma {c.gamma:g} is outside [{low:g}, {high:g}]; set it to the camera's "
                               "output gamma (1 for linear frames, about 2.2 for a webcam's sRGB frames) or " + fix)
    return c


def _save_yaml(calibration: Calibration, path: str) -> None:
    import cv2

    fs = cv2.FileStorage(path, cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_FORMAT_YAML)
    if not fs.isOpened():
        raise ConfigurationError(f"cannot write {path}; check the directory and permissions")
    try:
        fs.write("format", FORMAT_NAME)
        fs.write("version", FORMAT_VERSION)
        fs.write("image_width", calibration.image_width)
        fs.write("image_height", calibration.image_height)
        fs.write("camera_matrix", calibration.camera_matrix)
        fs.write("distortion_coefficients", calibration.distortion.reshape(1, 5))
        fs.write("intrinsics_source", calibration.intrinsics_source)
        if calibration.image_to_floor is not None:
            fs.write("image_to_floor", calibration.image_to_floor)
        fs.write("marker_height", float(calibration.marker_height))
        if calibration.landmarks:
            rows = np.array([[lm.landmark_id, lm.x, lm.y, lm.u, lm.v, lm.error_mm, float(lm.inlier)]
                             for lm in calibration.landmarks], float)
            fs.write("landmarks_id_x_y_u_v_errormm_inlier", rows)
        if math.isfinite(calibration.rms_error_mm):
            fs.write("rms_error_mm", calibration.rms_error_mm)
        if math.isfinite(calibration.max_error_mm):
            fs.write("max_error_threshold_mm", float(calibration.max_error_mm))
        fs.write("gamma", float(calibration.gamma))
        fs.write("note", calibration.note or "-")
    finally:
        fs.release()


def _load_yaml(path: str) -> Calibration:
    import cv2

    try:
        fs = cv2.FileStorage(path, cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError):  # OpenCV's parser raises either on a broken file
        fs = None
    if fs is None or not fs.isOpened():
        raise CalibrationError(f"{path} is not readable OpenCV YAML; recreate it with `testbed calibrate`")
    try:
        if fs.getNode("format").string() != FORMAT_NAME:
            raise CalibrationError(f"{path} is not a testbed calibration; make one with `testbed calibrate`")
        k = fs.getNode("camera_matrix").mat()
        dist = fs.getNode("distortion_coefficients").mat()
        if k is None or dist is None:
            raise CalibrationError(f"{path} lacks camera_matrix or distortion_coefficients; recreate it")
        h_node = fs.getNode("image_to_floor")
        h_floor = None if h_node.empty() else h_node.mat()
        rows = fs.getNode("landmarks_id_x_y_u_v_errormm_inlier")
        landmarks = []
        if not rows.empty():
            for r in np.atleast_2d(rows.mat()):
                landmarks.append(LandmarkResidual(int(r[0]), r[1], r[2], r[3], r[4], r[5], bool(r[6])))
        thr = fs.getNode("max_error_threshold_mm")
        gamma = fs.getNode("gamma")
        note = fs.getNode("note").string()
        if k.size != 9 or dist.size not in (4, 5, 8, 12, 14) or (h_floor is not None and h_floor.size != 9):
            raise CalibrationError(f"{path}: camera_matrix must be 3x3, distortion_coefficients 4, 5, 8, 12 or 14 "
                                   "numbers and image_to_floor 3x3; recreate it with `testbed calibrate`")
        try:
            calibration = Calibration(int(fs.getNode("image_width").real()), int(fs.getNode("image_height").real()),
                                      k, dist.reshape(-1), h_floor, fs.getNode("marker_height").real(),
                                      fs.getNode("intrinsics_source").string() or "given", landmarks,
                                      thr.real() if not thr.empty() else float("nan"), "" if note == "-" else note,
                                      gamma.real() if not gamma.empty() else 1.0)
        except (ValueError, OverflowError, np.linalg.LinAlgError) as error:
            raise CalibrationError(f"{path} is damaged ({error}); recreate it with `testbed calibrate`") from None
        return check_calibration(calibration, path)
    except cv2.error as error:
        raise CalibrationError(f"{path} is not readable OpenCV YAML ({str(error).strip().splitlines()[-1]}); "
                               "recreate it with `testbed calibrate`") from None
    finally:
        fs.release()
