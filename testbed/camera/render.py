"""Renderer: the arena floor with landmarks, E-puck bodies and their markers, through the camera.

Everything is drawn through the full camera model (pinhole + distortion) with exact area
anti-aliasing. Speed comes from doing once what does not change:

* the floor, the surround and the landmarks are rasterised once per camera, with the gain map
  (illumination, vignetting) and the lens blur applied: the frame's starting point;
* each marker ID (with the robot's top around its card) is rasterised once into a texture in
  the marker's own plane, with a texel about one pixel across;
* per frame, each robot touches only a small patch: its body outline (the hull of the projected
  bottom and top circles) is filled, its texture is warped in with the local homography of its
  top plane (corrected so the marker centre lands exactly on its projection, distortion
  included; an affine warp where that is the same to 1e-3 px), and for motion blur both are
  averaged over sub-poses spread over the exposure; the robot's layer is then lens-blurred and
  laid over the frame, far robots before near ones where they overlap (see
  :func:`painter_order`; in crowded frames the layers are drawn on two threads and still laid
  in that order);
* noise comes from a buffer drawn once (see :class:`~testbed.camera.effects.NoiseSource`).
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np

from testbed.camera.effects import Effects, NoiseSource, gain_map, gamma_lut, jpeg_roundtrip
from testbed.camera.model import CameraModel
from testbed.camera.raster import rasterise
from testbed.camera.scene import MarkerShapes, Scene, place

#: Samples per pixel (per axis) of the static rasterisation.
SUPERSAMPLE = 4
#: Largest image motion (px) between two sub-poses of the motion blur (the lens blur smooths
#: what is left).
BLUR_STEP_PX = 1.0
#: Most sub-poses per robot per frame.
MAX_SUBPOSES = 16
#: Vertices of the circles of a robot's body outline.
BODY_VERTICES = 32
#: Largest error (px) anywhere on a marker's texture for which its warp is made affine.
AFFINE_TOLERANCE_PX = 1e-3
#: Robots in a frame from which their layers are drawn on two threads.
PARALLEL_MIN_ROBOTS = 16

_POOL: ThreadPoolExecutor | None = None


def _layer_pool() -> ThreadPoolExecutor:
    """The one worker thread that draws half of the robots' layers in crowded frames."""
    global _POOL
    if _POOL is None:
        _POOL = ThreadPoolExecutor(max_workers=1, thread_name_prefix="camera-layers")
    return _POOL


def interpolate_poses(start: np.ndarray, end: np.ndarray, fraction: float) -> np.ndarray:
    """Poses (N,3) a ``fraction`` of the way from ``start`` to ``end`` (N,3); heading the short way."""
    d = end - start
    d[:, 2] = (d[:, 2] + np.pi) % (2.0 * np.pi) - np.pi
    return start + fraction * d


def painter_order(camera_centre: np.ndarray, robots_xy: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> list[int]:
    """Order in which to lay robots' layers so that nearer robots cover farther ones.

    Args:
        camera_centre: the camera's optical centre (3,) (or its foot (2,)) in the arena frame, m.
        robots_xy: the robots' positions (N, 2) on the floor, m.
        lo, hi: each robot's image patch [lo, hi) (N, 2) px, (u, v).

    Returns:
        Robot indices, a permutation of range(N).

    Every robot is the same vertical cylinder on the floor with its top below the camera, so a
    ray to a robot's top never passes through another robot (it descends towards the top and
    stays above every top), and a robot can hide only the side of a robot farther out from the
    camera's foot: the bisector between two disjoint, equal footprints separates them, and a
    ray from a camera whose foot lies on the far robot's side of it never reaches the near
    footprint. Laying robots by decreasing horizontal distance from the camera's foot (the
    order of the distances from the camera centre to the marker centres, all at one height) is
    therefore exact painter's order, for a tilted camera too.

    Only robots whose patches overlap need that order between them, so the result is the list
    order changed just enough for that: each robot takes the place (in the list) of the
    earliest of the nearer robots it overlaps, directly or through a chain, if that is earlier
    than its own, and goes just before it. Layers that do not overlap touch disjoint pixels, so
    the image is that of a full far-to-near sort, while the patches stay in about list order,
    which for large formations keeps memory access local (a full sort by distance costs ~5 %
    more at 100 robots). Equal distances keep the list order, so the order, and the image, are
    deterministic.
    """
    n = len(robots_xy)
    overlap = np.less.outer(lo[:, 0], hi[:, 0])  # (N, N): patch i starts before patch j ends, ...
    overlap &= np.less.outer(lo[:, 1], hi[:, 1])
    overlap &= overlap.T  # ... and the other way round, on both axes
    if np.count_nonzero(overlap) == np.count_nonzero(overlap.diagonal()):
        return list(range(n))  # no two patches overlap: any order gives the same image
    first, second = np.nonzero(overlap)
    upper = first < second  # each overlapping pair once, first < second in the list
    first, second = first[upper], second[upper]
    d = np.asarray(robots_xy, dtype=float)[:, :2] - np.asarray(camera_centre, dtype=float)[:2]
    d2 = np.einsum("ij,ij->i", d, d)
    second_is_farther = d2[second] > d2[first]  # equal distances: the first in the list counts as farther
    if not second_is_farther.any():
        return list(range(n))  # the list already lays every far robot before its near neighbours
    # Depth rank: 0 for the nearest robot; at equal distance the later in the list is nearer.
    rank = np.empty(n, dtype=int)
    rank[np.lexsort((-np.arange(n), d2))] = np.arange(n)
    far = np.where(second_is_farther, second, first)
    near = np.where(second_is_farther, first, second)
    place = list(range(n))
    # Near before far, so a robot's nearer neighbours have their final place when it takes one.
    by_depth = np.argsort(rank[far], kind="stable")
    for f, m in zip(far[by_depth].tolist(), near[by_depth].tolist()):
        if place[m] < place[f]:
            place[f] = place[m]
    # Same place: the farther first. Every far robot ends at or before its near neighbours' place.
    return np.lexsort((-rank, place)).tolist()


def _subdivide(polygon: np.ndarray, max_edge: float) -> np.ndarray:
    """Polygon (K,2) with long edges split so that none exceeds ``max_edge`` (same units)."""
    out = []
    n = len(polygon)
    for i in range(n):
        a, b = polygon[i], polygon[(i + 1) % n]
        pieces = max(1, int(math.ceil(np.linalg.norm(b - a) / max_edge)))
        t = np.arange(pieces)[:, None] / pieces
        out.append(a + t * (b - a))
    return np.vstack(out)


def _affine_where_exact(homs: np.ndarray, half_sizes: np.ndarray) -> list[np.ndarray]:
    """Each robot's warps: affine (K, 2, 3) where that is exact enough, else the homographies (K, 3, 3).

    Args:
        homs: texture-to-image homographies (N, K, 3, 3) of N robots' K sub-poses.
        half_sizes: texture centre index c (N, K); a texture spans [0, 2c] on both axes.

    The affine map is the first-order expansion of the homography H about the texture centre p0,
    so the marker centre lands where it did. With x0 = x(p0), w the third row's value and J the
    Jacobian, the expansion's error at p is |x(p) - x0| |w(p) - w0| / |w0|, which over the
    texture is at most  c (|J e_u| + |J e_v|) D / (|w0| - D),  D = c (|h20| + |h21|).
    Where that bound is below AFFINE_TOLERANCE_PX (a camera looking straight down gives
    D = 0), the cheaper affine warp draws the same image.
    """
    c = half_sizes[..., None]
    n0 = homs[..., :, 0] * c + homs[..., :, 1] * c + homs[..., :, 2]  # (N,K,3): H (c, c, 1)
    w0 = n0[..., 2:3]
    x0 = n0[..., :2] / w0
    jac = (homs[..., :2, :2] - x0[..., :, None] * homs[..., 2:3, :2]) / w0[..., None]  # (N,K,2,2)
    reach = np.abs(homs[..., 2, 0]) + np.abs(homs[..., 2, 1])
    d = c[..., 0] * reach
    spread = c[..., 0] * np.linalg.norm(jac, axis=-2).sum(axis=-1)
    with np.errstate(divide="ignore"):
        bound = np.where(d < np.abs(w0[..., 0]), spread * d / (np.abs(w0[..., 0]) - d), np.inf)
    exact = np.all(bound < AFFINE_TOLERANCE_PX, axis=1)
    affine = np.concatenate([jac, (x0 - (jac @ np.concatenate([c, c], axis=-1)[..., None])[..., 0])[..., None]],
                            axis=-1)
    return [affine[i] if exact[i] else homs[i] for i in range(len(homs))]


class Renderer:
    """Draws frames of one camera over one scene; caches everything static.

    Args:
        camera: the camera model.
        scene: arena, landmarks and robot body appearance.
        effects: image effects.
        seed: seed of the noise and fixed-pattern noise.
        shapes: marker drawings (the design module's, by default).
    """

    def __init__(self, camera: CameraModel, scene: Scene, effects: Effects, seed: int = 0,
                 shapes: MarkerShapes | None = None) -> None:
        self.camera = camera
        self.scene = scene
        self.effects = effects
        self.shapes = shapes or MarkerShapes()
        scene.check(self.shapes)
        self.channels = 3 if effects.colour else 1
        self.seed = int(seed)
        self._gain = gain_map(camera, effects, seed)  # (H, W)
        self._gain_white = (self._gain * np.float32(effects.white_level))[:, :, None]
        self._gain_white2d = np.ascontiguousarray(self._gain_white[:, :, 0])
        body = scene.body
        self._side = np.asarray(self._colour(body.side_reflectance, body.side_colour), dtype=np.float32).reshape(-1)
        # G s: the gain times the body side's colour, (H, W) or (H, W, 3)
        self._gain_side = self._gain_white2d * self._side[0] if self.channels == 1 else self._gain_white * self._side
        self._background = self._blur_to_uint8(self._render_background())
        self._textures: dict[int, tuple[np.ndarray, float]] = {}
        top = scene.body.top_height
        self.marker_height = self.shapes.robot_marker_height
        self.top_height = self.marker_height if top is None else float(top)
        self._texel = camera.ground_sampling_distance(self.marker_height)
        self._noise = NoiseSource(self._background.shape if self.channels == 3 else
                                  self._background.shape[:2], effects, seed) if effects.has_noise else None
        self._background16 = self._background.astype(np.int16)
        self._work16 = np.empty_like(self._background16)  # the frame being drawn, reused
        self._sigma_map = self._noise.sigma_map(self._background) if self._noise is not None else None
        self._touched: list[tuple[int, int, int, int]] = []
        self._gamma = gamma_lut(effects.gamma)
        if effects.psf_sigma > 0:
            radius = max(1, int(math.ceil(2.0 * effects.psf_sigma)))
            taps = np.exp(-0.5 * (np.arange(-radius, radius + 1) / effects.psf_sigma) ** 2)
            taps = (taps / taps.sum()).astype(np.float32)
            self._outline_kernel = (taps, taps / np.float32(255.0))
        else:
            self._outline_kernel = None
        # px the lens blur reaches beyond the outline's anti-aliased edge (patch bounds add that pixel)
        self._margin = int(math.ceil(2.0 * effects.psf_sigma))
        self._camera_centre = camera.centre  # robots' layers are laid far-to-near from it
        circle = np.linspace(0.0, 2.0 * np.pi, BODY_VERTICES, endpoint=False)
        self._body_circle = np.column_stack([np.cos(circle), np.sin(circle)]) * scene.body.radius

    # ------------------------------------------------------------------ colours
    def _colour(self, grey: float, bgr: tuple[float, float, float] | None = None):
        if self.channels == 1:
            return float(grey)
        if bgr is None:
            return (float(grey),) * 3
        return tuple(float(c) for c in bgr)

    # ------------------------------------------------------------------ static parts
    def _floor_layers(self) -> list:
        cam = self.camera
        sc = self.scene
        w, h = cam.width, cam.height
        big = 4.0 * max(w, h)
        layers = [(np.array([[-big, -big], [w + big, -big], [w + big, h + big], [-big, h + big]]),
                   self._colour(sc.surround_reflectance, sc.surround_colour))]
        hx, hy = sc.arena_width / 2, sc.arena_depth / 2
        arena = _subdivide(np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]]), 0.005)
        layers.append((self._project_floor(arena), self._colour(sc.floor_reflectance, sc.floor_colour)))
        for lm in sc.landmarks:
            for polygon, reflectance in self.shapes.landmark(lm.landmark_id):
                world = place(_subdivide(np.asarray(polygon, dtype=float), 0.002), lm.x, lm.y, lm.heading, 0.0)
                layers.append((cam.project(world), self._colour(reflectance)))
        return layers

    def _project_floor(self, polygon_xy: np.ndarray) -> np.ndarray:
        """Pixels of a floor polygon (K,2) m; parts behind the camera are clamped to a far ring."""
        world = np.column_stack([polygon_xy, np.zeros(len(polygon_xy))])
        cam_pts = self.camera.to_camera(world)
        cam_pts[:, 2] = np.maximum(cam_pts[:, 2], 1e-3)
        return self.camera.distort_normalised(cam_pts[:, :2] / cam_pts[:, 2:3])

    def _render_background(self) -> np.ndarray:
        cam = self.camera
        layers = self._floor_layers()
        out = np.empty((cam.height, cam.width, self.channels), dtype=np.float32)
        tile = 64
        for v0 in range(0, cam.height, tile):
            rows = min(tile, cam.height - v0)
            colour, _ = rasterise(layers, (0.0, float(v0)), (rows, cam.width), self.channels, SUPERSAMPLE)
            out[v0:v0 + rows] = colour
        out *= self._gain_white
        return out

    def _blur_to_uint8(self, image: np.ndarray) -> np.ndarray:
        sigma = self.effects.psf_sigma
        blurred = cv2.GaussianBlur(image, (0, 0), sigma, borderType=cv2.BORDER_REFLECT) if sigma > 0 else image
        if blurred.ndim == 2:
            blurred = blurred[:, :, None]
        u8 = np.clip(np.round(blurred), 0, 255).astype(np.uint8)
        return u8 if self.channels == 3 else u8[:, :, 0]

    @property
    def background(self) -> np.ndarray:
        """The frame without robots and without noise: (H, W) or (H, W, 3) uint8."""
        return self._background

    def marker_texture(self, marker_id: int) -> tuple[np.ndarray, float]:
        """Texture of a robot's top, and its half-size (texels).

        The texture, (n, n) or (n, n, 3) float32, holds the top's premultiplied colour c minus
        the body side's colour s times the top's coverage a: c - s a (see :meth:`_composite`).

        Texel (i, j) shows the point (u, v) = ((j - c) t, (i - c) t) of the marker plane, with
        c = (n - 1) / 2 and t the texel size; u is the robot's heading, v its left.
        """
        marker_id = int(marker_id)
        if marker_id not in self._textures:
            texel = self._texel
            radius = self.scene.body.radius
            half = int(math.ceil(radius / texel)) + 2 + int(math.ceil(3.0 * self.effects.psf_sigma))
            n = 2 * half + 1
            c = float(half)
            body = self.scene.body
            layers = [(self._body_circle / texel + c, self._colour(body.top_reflectance, body.top_colour))]
            for polygon, reflectance in self.shapes.robot(marker_id):
                layers.append((np.asarray(polygon, dtype=float) / texel + c, self._colour(reflectance)))
            colour, alpha = rasterise(layers, (0.0, 0.0), (n, n), self.channels, SUPERSAMPLE)
            if self.effects.psf_sigma > 0:
                # The lens blur of the robot's top, applied in its own plane where a texel is about
                # a pixel: per frame only the warp remains.
                sigma = self.effects.psf_sigma * self.camera.ground_sampling_distance(self.marker_height) / texel
                colour = cv2.GaussianBlur(colour, (0, 0), sigma, borderType=cv2.BORDER_CONSTANT)
                if colour.ndim == 2:
                    colour = colour[:, :, None]
                alpha = cv2.GaussianBlur(alpha, (0, 0), sigma, borderType=cv2.BORDER_CONSTANT)
            # Stored relative to the body side's colour (see _composite): c - side * alpha.
            colour = colour - self._side.reshape(1, 1, -1) * alpha[:, :, None]
            if self.channels == 1:
                texture = np.ascontiguousarray(colour[:, :, 0], dtype=np.float32)
            else:
                texture = np.ascontiguousarray(colour, dtype=np.float32)
            self._textures[marker_id] = (texture, c)
        return self._textures[marker_id]

    # ------------------------------------------------------------------ per frame
    def marker_centres(self, poses: np.ndarray) -> np.ndarray:
        """True projections (N,2) px of the marker centres of robots at poses (N,3)."""
        poses = np.asarray(poses, dtype=float).reshape(-1, 3)
        pts = np.column_stack([poses[:, :2], np.full(len(poses), self.marker_height)])
        return self.camera.project(pts)

    def _subpose_count(self, start: np.ndarray, end: np.ndarray) -> np.ndarray:
        """Sub-poses (N,) needed so that no image point moves more than BLUR_STEP_PX between them."""
        if not self.effects.motion_blur:
            return np.ones(len(start), dtype=int)
        c0 = self.marker_centres(start)
        c1 = self.marker_centres(end)
        gsd = self._texel
        dtheta = np.abs((end[:, 2] - start[:, 2] + np.pi) % (2 * np.pi) - np.pi)
        motion = np.linalg.norm(c1 - c0, axis=1) + dtheta * self.scene.body.radius / gsd
        k = np.ceil(motion / BLUR_STEP_PX).astype(int)
        return np.clip(k, 1, MAX_SUBPOSES)

    def _outline_and_homography(self, poses: np.ndarray, half_sizes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Body outline points (M, 2V, 2) px and texture-to-image homographies (M, 3, 3).

        Args:
            poses: robot poses (M,3).
            half_sizes: texture centre index c (M,) of each robot's texture.

        The homography is the exact pinhole image of the marker plane followed by the first-order
        (affine) expansion of the lens distortion about the marker centre, so the centre lands
        exactly on its projection and the rest of the marker within a few hundredths of a pixel.
        """
        cam = self.camera
        m = len(poses)
        v = BODY_VERTICES
        circ = self._body_circle
        bx = poses[:, 0:1] + circ[None, :, 0]
        by = poses[:, 1:2] + circ[None, :, 1]
        bottom = np.stack([bx, by, np.zeros_like(bx)], axis=-1)
        top = np.stack([bx, by, np.full_like(bx, self.top_height)], axis=-1)
        outline = cam.project(np.concatenate([bottom, top], axis=1).reshape(-1, 3)).reshape(m, 2 * v, 2)

        r = cam.rotation
        c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        a_u = c[:, None] * r[:, 0] + s[:, None] * r[:, 1]  # (M,3): d X_c / d u
        a_v = -s[:, None] * r[:, 0] + c[:, None] * r[:, 1]
        centres = np.column_stack([poses[:, :2], np.full(m, self.marker_height)])
        b = centres @ r.T + cam.tvec  # (M,3): marker centre in the camera frame
        plane = np.stack([a_u, a_v, b], axis=2)  # (M,3,3): (u, v, 1) -> X_c
        tau = self._texel
        tex = np.zeros((m, 3, 3))
        tex[:, 0, 0] = tau
        tex[:, 1, 1] = tau
        tex[:, 0, 2] = -half_sizes * tau
        tex[:, 1, 2] = -half_sizes * tau
        tex[:, 2, 2] = 1.0
        h_norm = plane @ tex
        xc = b[:, :2] / b[:, 2:3]
        jac, dist = self._distortion_jacobian(xc)
        affine = np.zeros((m, 3, 3))
        affine[:, :2, :2] = jac
        affine[:, :2, 2] = dist - np.einsum("mij,mj->mi", jac, xc)
        affine[:, 2, 2] = 1.0
        k = cam.camera_matrix
        return outline, k[None] @ affine @ h_norm

    def _distortion_jacobian(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distorted normalised points (M,2) and the Jacobian (M,2,2) of the distortion at xy (M,2)."""
        k1, k2, p1, p2, k3 = self.camera.distortion
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        g = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r^2
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        jac = np.empty((len(xy), 2, 2))
        jac[:, 0, 0] = radial + 2.0 * g * x * x + 2.0 * p1 * y + 6.0 * p2 * x
        jac[:, 0, 1] = 2.0 * g * x * y + 2.0 * p1 * x + 2.0 * p2 * y
        jac[:, 1, 0] = jac[:, 0, 1]
        jac[:, 1, 1] = radial + 2.0 * g * y * y + 6.0 * p1 * y + 2.0 * p2 * x
        return jac, np.column_stack([xd, yd])

    def render(self, poses_start: np.ndarray, poses_end: np.ndarray, ids, frame_index: int = 0) -> np.ndarray:
        """One image of robots moving from ``poses_start`` to ``poses_end`` (N,3) during the exposure.

        Args:
            poses_start, poses_end: true poses (N,3) [x, y, heading] at exposure start and end.
            ids: marker IDs (N,).
            frame_index: selects the noise realisation (same index, same noise).

        Returns:
            (H, W) or (H, W, 3) uint8.
        """
        start = np.asarray(poses_start, dtype=float).reshape(-1, 3)
        end = np.asarray(poses_end, dtype=float).reshape(-1, 3)
        ids = np.asarray(ids, dtype=int).reshape(-1)
        if not (len(start) == len(end) == len(ids)):
            raise ValueError(f"poses_start {start.shape}, poses_end {end.shape} and ids {ids.shape} "
                             "must describe the same N robots")
        image = self._work16
        np.copyto(image, self._background16)
        self._touched = []
        if len(ids):
            self._draw_robots(image, start, end, ids)
        if self._noise is not None:
            image = self._noise.apply(image, frame_index, self._sigma_map, self._touched)
        else:
            np.clip(image, 0, 255, out=image)
            image = image.astype(np.uint8)
        if self._gamma is not None:
            image = cv2.LUT(image, self._gamma)
        if self.effects.jpeg_quality > 0:
            image = jpeg_roundtrip(image, self.effects.jpeg_quality)
        return image

    def _draw_robots(self, image: np.ndarray, start: np.ndarray, end: np.ndarray, ids: np.ndarray) -> None:
        cam = self.camera
        cache = self._textures
        textures = [cache[i] if i in cache else self.marker_texture(i) for i in ids.tolist()]
        counts = self._subpose_count(start, end)
        kmax = int(counts.max())
        # Sub-pose j of robot i sits at fraction (j + 0.5) / counts[i] of the exposure.
        n = len(ids)
        j = np.arange(kmax)
        fractions = np.where(j[None, :] < counts[:, None], (j[None, :] + 0.5) / counts[:, None], 0.5)  # (N,K)
        delta = self._pose_delta(start, end)
        poses = (start[:, None, :] + fractions[:, :, None] * delta[:, None, :]).reshape(-1, 3)
        half_sizes = np.repeat([t[1] for t in textures], kmax)
        outlines, homs = self._outline_and_homography(poses, half_sizes)
        outlines = outlines.reshape(n, kmax, -1, 2)
        homs = homs.reshape(n, kmax, 3, 3)
        m = self._margin
        # (N, 2, K*2V): a reduction over the last, contiguous axis is much faster than over the middle one.
        flat = np.ascontiguousarray(outlines.reshape(n, -1, 2).transpose(0, 2, 1))
        lo = np.floor(flat.min(axis=2)).astype(int) - m - 1
        hi = np.ceil(flat.max(axis=2)).astype(int) + m + 2
        lo = np.maximum(lo, 0)
        hi[:, 0] = np.minimum(hi[:, 0], cam.width)
        hi[:, 1] = np.minimum(hi[:, 1], cam.height)
        # Patch coordinates, fixed-point outlines (1/16 px) and patch homographies for all at once.
        shift = 4
        outlines_fx = np.round((outlines - lo[:, None, None, :]) * (1 << shift)).astype(np.int32)
        to_patch = np.zeros((n, 1, 3, 3))
        to_patch[:, 0, 0, 0] = to_patch[:, 0, 1, 1] = to_patch[:, 0, 2, 2] = 1.0
        to_patch[:, 0, :2, 2] = -lo
        homs = to_patch @ homs
        warps = _affine_where_exact(homs, half_sizes.reshape(n, kmax))
        lo_list, hi_list, count_list = lo.tolist(), hi.tolist(), counts.tolist()
        visible = np.all(hi > lo, axis=1).tolist()
        # Painter's order: a near robot's body hides the side of a far one, never the reverse.
        order = painter_order(self._camera_centre, start[:, :2] + 0.5 * delta[:, :2], lo, hi)  # mid-exposure
        jobs = [(lo_list[i], hi_list[i], outlines_fx[i], warps[i], count_list[i], textures[i][0])
                for i in order if visible[i]]
        if len(jobs) >= PARALLEL_MIN_ROBOTS:
            # The layers are independent (OpenCV releases the GIL while it draws): half of them are
            # drawn on a second thread. Compositing keeps the painter's order, so the image is the same.
            other = _layer_pool().submit(self._robot_layers, jobs[1::2], shift)
            mine = self._robot_layers(jobs[0::2], shift)
            theirs = other.result()
            layers = [None] * len(jobs)
            layers[0::2], layers[1::2] = mine, theirs
        else:
            layers = self._robot_layers(jobs, shift)
        for (lo_i, hi_i, *_), (colour, alpha) in zip(jobs, layers):
            self._composite(image, lo_i, hi_i, colour, alpha)

    @staticmethod
    def _pose_delta(start: np.ndarray, end: np.ndarray) -> np.ndarray:
        d = end - start
        d[:, 2] = (d[:, 2] + np.pi) % (2.0 * np.pi) - np.pi
        return d

    def _robot_layers(self, jobs, shift) -> list[tuple[np.ndarray, np.ndarray]]:
        """:meth:`_robot_layer` of each ``(lo, hi, outlines, warps, k, texture)`` in ``jobs``."""
        return [self._robot_layer(lo, hi, outlines, warps, k, texture, shift)
                for lo, hi, outlines, warps, k, texture in jobs]

    def _robot_layer(self, lo, hi, outlines, warps, k, texture, shift) -> tuple[np.ndarray, np.ndarray]:
        """One robot's top colour and body coverage over the patch [lo, hi), averaged over its k sub-poses.

        ``lo`` and ``hi`` are (u, v) pixel bounds as Python ints.
        ``outlines`` (K, 2V, 2) int32 are the body outlines in patch pixels with ``shift``
        fractional bits, ``warps`` the texture-to-patch maps: affine (K, 2, 3) or homographies
        (K, 3, 3).

        Returns ``(colour, alpha)``: the warped texture (c - s a, see :meth:`_composite`) and the
        lens-blurred coverage m of the body outline, (h, w) float32 (colour (h, w, 3) in colour).
        The lens blur of the top is in its texture; the outline is blurred the same way.
        """
        x0, y0 = lo
        x1, y1 = hi
        pw, ph = x1 - x0, y1 - y0
        nc = self.channels
        warp = cv2.warpAffine if warps.shape[1] == 2 else cv2.warpPerspective
        mask = np.zeros((ph, pw), dtype=np.uint8)
        if k == 1:
            cv2.fillConvexPoly(mask, cv2.convexHull(outlines[0]), 255, lineType=cv2.LINE_AA, shift=shift)
            colour = warp(texture, warps[0], (pw, ph), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            hull_sum = mask
        else:
            colour = np.zeros((ph, pw) if nc == 1 else (ph, pw, nc), dtype=np.float32)
            hull_sum = np.zeros((ph, pw), dtype=np.float32)
            for j in range(k):
                if j:
                    mask.fill(0)
                cv2.fillConvexPoly(mask, cv2.convexHull(outlines[j]), 255, lineType=cv2.LINE_AA, shift=shift)
                colour += warp(texture, warps[j], (pw, ph), flags=cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=0)
                hull_sum += mask
        if k > 1:
            colour *= np.float32(1.0 / k)
        if self._outline_kernel is not None:
            # Lens blur and the scaling to coverage (1/255 per sub-pose) in one separable pass.
            row, col = self._outline_kernel
            alpha = cv2.sepFilter2D(hull_sum, cv2.CV_32F, row, col if k == 1 else col * np.float32(1.0 / k),
                                    borderType=cv2.BORDER_CONSTANT)
        else:
            alpha = hull_sum * np.float32(1.0 / 255.0 / k)
        return colour, alpha

    def _composite(self, image, lo, hi, colour, alpha) -> None:
        """Lay a robot's layer (from :meth:`_robot_layer`) over ``image`` (int16) in [lo, hi).

        Over the floor T lies the body: its outline (coverage m, side colour s) under its top
        (colour c, coverage a inside the outline). The frame becomes
            T (1 - m) + G (c - s a + s m)  =  T + m (G s - T) + G (c - s a),
        G the gain; the texture stores c - s a. Where the top's rim is the outline, m = a once
        the outline gets the same lens blur. Robots laid earlier (farther from the camera, see
        :func:`painter_order`) stay under it where they overlap in the image.
        """
        x0, y0 = lo
        x1, y1 = hi
        target = image[y0:y1, x0:x1]
        change = self._gain_side[y0:y1, x0:x1] - target
        if self.channels == 1:
            change *= alpha
            cv2.accumulateProduct(colour, self._gain_white2d[y0:y1, x0:x1], change)
        else:
            change *= alpha[:, :, None]
            colour *= self._gain_white[y0:y1, x0:x1]
            change += colour
        np.rint(change, out=change)
        np.add(target, change, out=target, casting="unsafe")
        self._touched.append((y0, y1, x0, x1))
