"""Pinhole camera with OpenCV's distortion model, mounted above the arena.

Frames and conventions
----------------------
* Arena frame (world): origin at the arena centre on the floor, x to the right and y up as seen
  from above, z up; metres.
* Camera frame: OpenCV's, x to the right of the image, y down the image, z along the optical
  axis. ``rvec``/``tvec`` map world points into it: ``X_c = R(rvec) X_w + tvec``.
* Pixels: OpenCV's convention, the centre of pixel (column j, row i) is at (u, v) = (j, i); the
  pixel covers [j - 0.5, j + 0.5) x [i - 0.5, i + 0.5).

Projection (the model of ``cv2.projectPoints``): with x = X_c/Z_c, y = Y_c/Z_c, r^2 = x^2 + y^2,

    x' = x (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2)
    y' = y (1 + k1 r^2 + k2 r^4 + k3 r^6) + p1 (r^2 + 2 y^2) + 2 p2 x y
    u = fx x' + cx,   v = fy y' + cy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from testbed.errors import ConfigurationError

#: Default image size of a C525-class 720p webcam (px).
DEFAULT_WIDTH = 1280
DEFAULT_HEIGHT = 720
#: Diagonal field of view of a Logitech C525 (deg); gives fx = fy ~ 1069 px at 1280x720.
C525_DIAGONAL_FOV_DEG = 69.0
#: Mild barrel distortion typical of such a lens (k1, k2, p1, p2, k3).
C525_DISTORTION = (-0.04, 0.02, 0.0005, -0.0003, 0.0)
#: Default mounting height of the camera centre above the floor (m).
DEFAULT_MOUNT_HEIGHT = 1.5


class ViewError(ConfigurationError):
    """The camera does not see everything it must (arena, landmarks, robots' tops)."""


def focal_from_diagonal_fov(width: int, height: int, fov_deg: float) -> float:
    """Focal length (px) of a pinhole with square pixels and the given diagonal field of view."""
    half_diagonal = 0.5 * math.hypot(width, height)
    return half_diagonal / math.tan(math.radians(fov_deg) / 2.0)


def rodrigues(rvec: np.ndarray) -> np.ndarray:
    """Rotation matrix (3,3) of a rotation vector (3,) (axis times angle, rad)."""
    rvec = np.asarray(rvec, dtype=float).reshape(3)
    angle = float(np.linalg.norm(rvec))
    if angle < 1e-15:
        return np.eye(3)
    k = rvec / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * (kx @ kx)


def rotation_to_rvec(rotation: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) of a rotation matrix (3,3) (inverse of :func:`rodrigues`)."""
    import cv2

    rvec, _ = cv2.Rodrigues(np.asarray(rotation, dtype=float))
    return rvec.reshape(3)


def overhead_pose(height: float, tilt_deg: float = 0.0, yaw_deg: float = 0.0,
                  target: tuple[float, float] = (0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera ``(rvec (3,), tvec (3,))`` of a camera ``height`` m above the floor.

    The optical axis passes through the floor point ``target`` (m). With no tilt and no yaw the
    image x axis is the arena's +x and the image's up direction is the arena's +y, as a user
    looking down at the arena sees it. ``tilt_deg`` tips the camera back towards -y (it then
    stands ``height * tan(tilt)`` behind the target, looking forward and down); ``yaw_deg``
    turns the image counter-clockwise about the optical axis as seen from above.
    """
    if not height > 0:
        raise ConfigurationError(f"camera height must be > 0 m above the floor, got {height}")
    if not -80.0 < tilt_deg < 80.0:
        raise ConfigurationError(f"camera tilt must be within (-80, 80) deg of vertical, got {tilt_deg}")
    tilt = math.radians(tilt_deg)
    target_w = np.array([target[0], target[1], 0.0])
    centre = target_w + np.array([0.0, -height * math.tan(tilt), height])
    z_c = target_w - centre
    z_c /= np.linalg.norm(z_c)
    x_c = np.array([1.0, 0.0, 0.0]) - z_c[0] * z_c
    x_c /= np.linalg.norm(x_c)
    y_c = np.cross(z_c, x_c)
    # Yaw: a counter-clockwise turn of the scene as seen from above is a turn of the camera axes
    # the other way about the (downward) optical axis.
    yaw = math.radians(yaw_deg)
    x_y = math.cos(yaw) * x_c + math.sin(yaw) * y_c
    y_y = -math.sin(yaw) * x_c + math.cos(yaw) * y_c
    rotation = np.vstack([x_y, y_y, z_c])
    tvec = -rotation @ centre
    return rotation_to_rvec(rotation), tvec


@dataclass
class CameraModel:
    """Intrinsics, distortion and pose of one camera.

    Attributes:
        camera_matrix: K (3,3), px.
        distortion: (k1, k2, p1, p2, k3) (5,), OpenCV's order.
        rvec, tvec: world-to-camera rotation vector (3,) and translation (3,) (m).
        width, height: image size (px).
    """

    camera_matrix: np.ndarray
    distortion: np.ndarray
    rvec: np.ndarray
    tvec: np.ndarray
    width: int = DEFAULT_WIDTH
    height: int = DEFAULT_HEIGHT
    _rotation: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.camera_matrix = np.asarray(self.camera_matrix, dtype=float).reshape(3, 3)
        self.distortion = np.asarray(self.distortion, dtype=float).reshape(-1)
        if self.distortion.shape != (5,):
            raise ConfigurationError(
                f"distortion must be 5 numbers (k1, k2, p1, p2, k3), got {self.distortion.size}")
        self.rvec = np.asarray(self.rvec, dtype=float).reshape(3)
        self.tvec = np.asarray(self.tvec, dtype=float).reshape(3)
        self.width = int(self.width)
        self.height = int(self.height)
        if self.width < 16 or self.height < 16:
            raise ConfigurationError(f"image size {self.width}x{self.height} px is too small; use >= 16x16")
        if not (self.camera_matrix[0, 0] > 0 and self.camera_matrix[1, 1] > 0):
            raise ConfigurationError("focal lengths fx, fy must be > 0 px")
        self._rotation = rodrigues(self.rvec)

    # ---------------------------------------------------------------- construction
    @classmethod
    def c525(cls, height: float = DEFAULT_MOUNT_HEIGHT, tilt_deg: float = 0.0, yaw_deg: float = 0.0,
             target: tuple[float, float] = (0.0, 0.0), width: int = DEFAULT_WIDTH,
             image_height: int = DEFAULT_HEIGHT, focal_px: float | None = None,
             distortion=C525_DISTORTION) -> "CameraModel":
        """A C525-class webcam (69 deg diagonal, mild barrel distortion) mounted overhead.

        ``height`` is the mount height above the floor (m); see :func:`overhead_pose` for
        ``tilt_deg``, ``yaw_deg`` and ``target``. ``focal_px`` overrides the focal length.
        """
        f = focal_px if focal_px is not None else focal_from_diagonal_fov(width, image_height,
                                                                           C525_DIAGONAL_FOV_DEG)
        k = np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (image_height - 1) / 2.0], [0.0, 0.0, 1.0]])
        rvec, tvec = overhead_pose(height, tilt_deg, yaw_deg, target)
        return cls(k, np.asarray(distortion, dtype=float), rvec, tvec, width, image_height)

    # ---------------------------------------------------------------- geometry
    @property
    def rotation(self) -> np.ndarray:
        """World-to-camera rotation matrix (3,3)."""
        return self._rotation

    @property
    def centre(self) -> np.ndarray:
        """Camera centre in the arena frame (3,), m."""
        return -self._rotation.T @ self.tvec

    def to_camera(self, points_world: np.ndarray) -> np.ndarray:
        """Camera-frame coordinates (M,3) of world points (M,3)."""
        return np.asarray(points_world, dtype=float) @ self._rotation.T + self.tvec

    def project(self, points_world: np.ndarray) -> np.ndarray:
        """Pixel coordinates (M,2) of world points (M,3), distortion included.

        Agrees with ``cv2.projectPoints(points, rvec, tvec, K, distortion)``. Points behind the
        camera give meaningless pixels; :meth:`check_view` rejects setups where that can happen.
        """
        pts = np.asarray(points_world, dtype=float).reshape(-1, 3)
        return self.distort_normalised(self._normalise(self.to_camera(pts)))

    @staticmethod
    def _normalise(points_camera: np.ndarray) -> np.ndarray:
        return points_camera[:, :2] / points_camera[:, 2:3]

    def distort_normalised(self, xy: np.ndarray) -> np.ndarray:
        """Pixels (M,2) of normalised pinhole coordinates (M,2) (x = X/Z, y = Y/Z)."""
        k1, k2, p1, p2, k3 = self.distortion
        x = xy[:, 0]
        y = xy[:, 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        k = self.camera_matrix
        return np.column_stack([k[0, 0] * xd + k[0, 1] * yd + k[0, 2], k[1, 1] * yd + k[1, 2]])

    def undistort_pixels(self, pixels: np.ndarray, iterations: int = 40) -> np.ndarray:
        """Normalised pinhole coordinates (M,2) of pixels (M,2): the inverse of distortion.

        Fixed-point iteration x <- (x_d - tangential(x)) / radial(x), which converges for the
        mild distortion of webcams; the result reprojects to within 1e-9 px.
        """
        px = np.asarray(pixels, dtype=float).reshape(-1, 2)
        k = self.camera_matrix
        yd = (px[:, 1] - k[1, 2]) / k[1, 1]
        xd = (px[:, 0] - k[0, 2] - k[0, 1] * yd) / k[0, 0]
        k1, k2, p1, p2, k3 = self.distortion
        x, y = xd.copy(), yd.copy()
        for _ in range(iterations):
            r2 = x * x + y * y
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            x = (xd - 2.0 * p1 * x * y - p2 * (r2 + 2.0 * x * x)) / radial
            y = (yd - p1 * (r2 + 2.0 * y * y) - 2.0 * p2 * x * y) / radial
        return np.column_stack([x, y])

    def pixel_rays(self, pixels: np.ndarray) -> np.ndarray:
        """Unit viewing directions (M,3) in the world frame of pixels (M,2) (distortion removed)."""
        xy = self.undistort_pixels(pixels)
        rays_c = np.column_stack([xy, np.ones(len(xy))])
        rays_w = rays_c @ self._rotation
        return rays_w / np.linalg.norm(rays_w, axis=1, keepdims=True)

    def pixel_to_plane(self, pixels: np.ndarray, z: float = 0.0) -> np.ndarray:
        """Arena-frame points (M,3) where the rays of pixels (M,2) meet the plane at height z (m)."""
        rays = self.pixel_rays(pixels)
        c = self.centre
        s = (z - c[2]) / rays[:, 2]
        return c + s[:, None] * rays

    def ground_sampling_distance(self, z: float = 0.0) -> float:
        """Size (m) on the plane at height z of one pixel at the image centre."""
        c = np.array([[self.camera_matrix[0, 2], self.camera_matrix[1, 2]],
                      [self.camera_matrix[0, 2] + 1.0, self.camera_matrix[1, 2]]])
        p = self.pixel_to_plane(c, z)
        return float(np.linalg.norm(p[1] - p[0]))

    # ---------------------------------------------------------------- checks
    def in_image(self, pixels: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Boolean (M,): pixels (M,2) at least ``margin`` px inside the image."""
        u = pixels[:, 0]
        v = pixels[:, 1]
        return ((u >= -0.5 + margin) & (u <= self.width - 0.5 - margin)
                & (v >= -0.5 + margin) & (v <= self.height - 0.5 - margin))

    def check_view(self, points_world: np.ndarray, what: str, margin: float = 1.0) -> None:
        """Raise :class:`ViewError` unless every world point (M,3) is in view.

        In view means in front of the camera, inside the image by ``margin`` px, and inside the
        region where the distortion polynomial still maps outward rays outward (beyond it, a
        strong k1 < 0 folds far points back into the picture, which a real lens does not do).
        """
        pts = np.asarray(points_world, dtype=float).reshape(-1, 3)
        cam = self.to_camera(pts)
        behind = cam[:, 2] <= 1e-9
        if behind.any():
            p = pts[np.argmax(behind)]
            raise ViewError(f"{what}: point ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m is behind the camera; "
                            "point the camera at the arena (check height, tilt and target)")
        xy = self._normalise(cam)
        r2 = np.sum(xy * xy, axis=1)
        k1, k2, _, _, k3 = self.distortion
        # d(r * radial(r))/dr > 0  <=>  1 + 3 k1 r^2 + 5 k2 r^4 + 7 k3 r^6 > 0
        monotonic = 1.0 + r2 * (3.0 * k1 + r2 * (5.0 * k2 + r2 * 7.0 * k3)) > 0.0
        if not monotonic.all():
            p = pts[np.argmin(monotonic)]
            raise ViewError(f"{what}: point ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m lies beyond the valid "
                            "range of the distortion model (k1, k2, k3); reduce the distortion or "
                            "raise the camera")
        px = self.distort_normalised(xy)
        inside = self.in_image(px, margin)
        if not inside.all():
            bad = int(np.argmin(inside))
            p, q = pts[bad], px[bad]
            raise ViewError(
                f"{what}: point ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m projects to pixel "
                f"({q[0]:.1f}, {q[1]:.1f}), outside the {self.width}x{self.height} image "
                f"(margin {margin:g} px); raise the camera (it is {self.centre[2]:.3f} m above the "
                "floor), reduce its tilt, or use a shorter focal length")

    def to_dict(self) -> dict:
        """Plain JSON-ready description (K, distortion, rvec, tvec, size)."""
        return {
            "width": self.width,
            "height": self.height,
            "camera_matrix": self.camera_matrix.tolist(),
            "distortion": self.distortion.tolist(),
            "rvec": self.rvec.tolist(),
            "tvec": self.tvec.tolist(),
            "centre_m": self.centre.tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict) -> "CameraModel":
        """Inverse of :meth:`to_dict`."""
        return cls(np.array(data["camera_matrix"]), np.array(data["distortion"]), np.array(data["rvec"]),
                   np.array(data["tvec"]), int(data["width"]), int(data["height"]))


def required_height(sees, low: float = 0.2, high: float = 20.0) -> float | None:
    """Least mount height (m) for which ``sees(height)`` is True (bisection), or None if none does."""
    if not sees(high):
        return None
    for _ in range(40):
        mid = 0.5 * (low + high)
        if sees(mid):
            high = mid
        else:
            low = mid
    return high
