"""Renderer: the arena floor with landmarks, E-puck bodies and their markers, through the camera.

Everything is drawn through the full camera model (pinhole + distortion) with exact area
anti-aliasing. Speed comes from doing once what does not change:

* the floor, the surround and the landmarks are rasterised once per camera, with the gain map
  (illumination, vignetting) and the lens blur applied; a small pool of noisy versions of that
  background (and a larger one of the landmark cards) is prepared, so per frame the background
  is one copy;
* each marker ID (with the robot's top around its card) is rasterised once into a texture in
  the marker's own plane, with a texel about one pixel across;
* per frame, each robot touches only a small patch: its body outline (the hull of the projected
  bottom and top circles) is filled with its exact area coverage, its texture is warped in with
  the local homography of its top plane (corrected so the marker centre lands exactly on its
  projection, distortion included), and for motion blur both are averaged over sub-poses
  spread over the exposure; the robot's layer is then lens-blurred and laid over the frame, far
  robots before near ones where they overlap (see :func:`painter_order`), and the patch gets
  fresh noise. A robot whose poses repeat is laid again from its kept layer (crowded frames
  too).
* the per-frame work is compiled code that releases the GIL
  (:mod:`testbed.camera.robot_geometry`, :mod:`testbed.camera.compositing`): a frame of
  separate robots is one call; crowded frames draw their layers on two threads.
"""

from __future__ import annotations

import math
import sys
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np

from testbed.camera.compositing import (SUBROWS, TEXTURE_PAD, composite_layers, draw_frame, finish_patches,
                                        pad_texture, render_frame, robot_layers, texture_reach)
from testbed.camera.effects import Effects, NoiseSource, gain_map, gamma_lut, jpeg_roundtrip, smooth_gain
from testbed.camera.model import CameraModel
from testbed.camera.raster import rasterise
from testbed.camera.robot_geometry import frame_geometry, mid_exposure_markers, project_points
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
#: Noisy background frames prepared per camera by default: as many as fit in
#: BACKGROUND_POOL_BYTES (so that they stay in the processor's cache: copying a frame from main
#: memory costs twice as much), at least 2, at most BACKGROUND_POOL_FRAMES. Frame k shows pool
#: frame k modulo the pool size outside the robots' patches and the landmark cards.
BACKGROUND_POOL_FRAMES = 16
BACKGROUND_POOL_BYTES = 4 * 2 ** 20
#: Noisy versions of the landmark cards (small regions, so many): frame k shows version k
#: modulo this prime, so a landmark looked at every n frames (n not a multiple of 61) cycles
#: through all of them.
LANDMARK_POOL_FRAMES = 61

#: Output frames a renderer keeps to draw into again when :attr:`Renderer.recycle_frames` is on
#: (a frame is reused only once nothing else holds it; the loop holds one or two at a time), and
#: beyond the background pool's size: a frame is drawn again only for its own pool slot.
RECYCLED_FRAMES = 6

#: Robots in a frame from which their layers are drawn on two threads.
PARALLEL_MIN_ROBOTS = 16

_NO_NOISE = np.zeros(1, dtype=np.int16)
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
                 shapes: MarkerShapes | None = None, background_pool: int | None = None,
                 static_cache: bool = False) -> None:
        self.camera = camera
        self.scene = scene
        self.effects = effects
        self.shapes = shapes or MarkerShapes()
        scene.check(self.shapes)
        self.channels = 3 if effects.colour else 1
        self.seed = int(seed)
        body = scene.body
        self._side = np.asarray(self._colour(body.side_reflectance, body.side_colour), dtype=np.float32).reshape(-1)
        self._scene_key: str | None = None  # set by _static_images when the static images are cached
        stored = self._static_images(static_cache)
        self._gain = stored["gain"]  # (H, W)
        self._gain_white = (self._gain * np.float32(effects.white_level))[:, :, None]
        self._gain_white2d = np.ascontiguousarray(self._gain_white[:, :, 0])
        self._background = stored["background"]
        self._textures: dict[int, tuple[np.ndarray, float]] = {}
        top = scene.body.top_height
        self.marker_height = self.shapes.robot_marker_height
        self.top_height = self.marker_height if top is None else float(top)
        self._texel = camera.ground_sampling_distance(self.marker_height)
        self._noise = NoiseSource(self._noise_shape(), effects, seed, buffer=stored.get("noise")) \
            if effects.has_noise else None
        # Per-frame work runs on planes (C, H, W): each channel contiguous.
        shape3 = (camera.height, camera.width, self.channels)
        self._background16 = np.ascontiguousarray(self._background.astype(np.int16).reshape(shape3).transpose(2, 0, 1))
        self._work16 = self._background16.copy()  # the noise-free frame being drawn; reset after each frame
        self._out_shape = (camera.height, camera.width * self.channels)  # channels interleaved
        self._gamma = gamma_lut(effects.gamma)
        self._output_lut = self._gamma if self._gamma is not None else np.zeros(0, dtype=np.uint8)
        if effects.psf_sigma > 0:
            radius = max(1, int(math.ceil(2.0 * effects.psf_sigma)))
            taps = np.exp(-0.5 * (np.arange(-radius, radius + 1) / effects.psf_sigma) ** 2)
            self._blur_taps = (taps / taps.sum()).astype(np.float32)
        else:
            self._blur_taps = np.ones(1, dtype=np.float32)
        # px the lens blur reaches beyond the outline's anti-aliased edge (patch bounds add that pixel)
        self._margin = int(math.ceil(2.0 * effects.psf_sigma))
        self._camera_centre = camera.centre  # robots' layers are laid far-to-near from it
        circle = np.linspace(0.0, 2.0 * np.pi, BODY_VERTICES, endpoint=False)
        self._body_circle = np.column_stack([np.cos(circle), np.sin(circle)]) * scene.body.radius
        self._camera_arrays = (np.ascontiguousarray(camera.camera_matrix, dtype=float),
                               np.ascontiguousarray(camera.distortion, dtype=float),
                               np.ascontiguousarray(camera.rotation, dtype=float),
                               np.ascontiguousarray(camera.tvec, dtype=float).reshape(3))
        # Noisy backgrounds, drawn once each on first use (see background_pool_size).
        frame_bytes = self._background.nbytes
        if self._noise is None:
            self.background_pool_size = 1
        elif background_pool is not None:
            self.background_pool_size = int(background_pool)
        else:
            self.background_pool_size = max(2, min(BACKGROUND_POOL_FRAMES, BACKGROUND_POOL_BYTES // frame_bytes))
        self._pool: list[np.ndarray | None] = [None] * self.background_pool_size
        self._landmark_rects = self._card_rects()  # (L, 4)
        self._landmark_pool: list[list[np.ndarray] | None] = [None] * LANDMARK_POOL_FRAMES
        self._no_rects = np.zeros((0, 4), dtype=np.int64)
        #: Draw into a frame returned earlier once nothing else holds it (no array, view or
        #: buffer of it is alive: its reference count says so), copying back only the pixels it
        #: differs from its pool frame by, instead of a new frame copied whole from the pool.
        #: Same images; only for callers that never write into the frames they are given (the
        #: loop's vision stage).
        self.recycle_frames = False
        self._frames: list[list] = []  # [frame (H, W * C), pool slot or -1, rects drawn (R, 4), free count]
        self._landmark_rect_list = self._landmark_rects.tolist()
        sizes = [(r1 - r0) * (c1 - c0) * self.channels for r0, r1, c0, c1 in self._landmark_rect_list]
        self._card_offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self._texture_stack = np.zeros((0, self.channels, 1, 1), dtype=np.float32)  # (T, C, n + 2P, n + 2P)
        self._texture_reach = np.zeros((0, self.channels))  # (T, C) texels
        self._texture_slots: dict[int, int] = {}
        self._last_ids = b""
        v = BODY_VERTICES
        self._no_robots = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64),
                           np.zeros((0, 2), np.int64), np.zeros((0, 2), np.int64), np.zeros((0, 1, 2 * v + 1, 2)),
                           np.zeros((0, 1), np.int64), np.zeros((0, 1, 3, 3)), np.zeros((0, 4), np.int64),
                           np.zeros(0, np.bool_))
        # Robots' layers of the last frame (robots standing still are not drawn again), see _reusable_layers.
        self._last_start = np.zeros((0, 3))
        self._last_end = np.zeros((0, 3))
        self._last_ids_array = np.zeros(0, dtype=int)
        self._last_valid = False
        self._layer_capacity = 0
        self._layer_alpha = np.empty(0, dtype=np.float32)
        self._layer_colour = np.empty((self.channels, 0), dtype=np.float32)
        self._last_slots: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        # The last crowded frame's robots and layers: (ids, start, end, offsets, alpha, colour).
        self._crowd_last: tuple | None = None

    def _noise_shape(self) -> tuple[int, ...]:
        h, w = self.camera.height, self.camera.width
        return (h, w, 3) if self.channels == 3 else (h, w)

    def _static_images(self, use_cache: bool) -> dict[str, np.ndarray]:
        """{"gain": (H, W) float32, "background": (H, W[, 3]) uint8, "noise": unit samples if noisy}:
        drawn, or with ``use_cache`` read back from :mod:`testbed.camera.static_cache` (the
        same arrays: the key covers everything they are drawn from)."""
        from testbed.camera import static_cache

        cam, effects = self.camera, self.effects
        shapes = {"gain": ((cam.height, cam.width), np.dtype(np.float32).str),
                  "background": (self._noise_shape(), np.dtype(np.uint8).str)}
        if effects.has_noise:
            shapes["noise"] = ((2 * int(np.prod(self._noise_shape())),), np.dtype(np.int16).str)
        stem = None
        if use_cache and static_cache.enabled() and type(self.shapes) is MarkerShapes:
            try:
                stem = static_cache.key(cam, self.scene, effects, self.seed, self.shapes, (SUPERSAMPLE,))
                # The seed-free parts (the rasterised floor, the robots' textures) are kept in this
                # process for the next renderer of the same camera and scene (another seed).
                self._scene_key = static_cache.scene_key(cam, self.scene, effects, self.shapes, (SUPERSAMPLE,))
            except TypeError:  # a scene or effects object with fields the key cannot read: draw
                stem = None
            stored = static_cache.load(stem, shapes) if stem is not None else None
            if stored is not None:
                return stored
        smooth = None if self._scene_key is None else static_cache.memo(("gain", self._scene_key),
                                                                         lambda: smooth_gain(cam, effects))
        gain = gain_map(cam, effects, self.seed, smooth)
        self._gain_white = (gain * np.float32(effects.white_level))[:, :, None]  # read by _render_background
        drawn = {"gain": gain, "background": self._blur_to_uint8(self._render_background(self._scene_key))}
        if effects.has_noise:
            drawn["noise"] = NoiseSource.unit_samples(int(np.prod(self._noise_shape())), self.seed)
        if stem is not None:
            static_cache.save(stem, drawn)
        return drawn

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

    def _render_background(self, scene_key: str | None = None) -> np.ndarray:
        """The noise-free background (H, W, C) float32 before the lens blur: the rasterised floor
        times the gain. With ``scene_key`` (:func:`testbed.camera.static_cache.scene_key`) the
        rasterised floor, which no seed changes, comes from this process's memo when an earlier
        renderer of the same key drew it."""
        if scene_key is None:
            floor = self._rasterise_floor()
        else:
            from testbed.camera import static_cache

            floor = static_cache.memo(("floor", scene_key), self._rasterise_floor)
        return floor * self._gain_white  # a new array: the memo's stays as drawn

    def _rasterise_floor(self) -> np.ndarray:
        """Floor, surround and landmarks (H, W, C) float32, before gain and blur."""
        cam = self.camera
        layers = self._floor_layers()
        out = np.empty((cam.height, cam.width, self.channels), dtype=np.float32)
        tile = 64
        for v0 in range(0, cam.height, tile):
            rows = min(tile, cam.height - v0)
            colour, _ = rasterise(layers, (0.0, float(v0)), (rows, cam.width), self.channels, SUPERSAMPLE)
            out[v0:v0 + rows] = colour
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
        if marker_id not in self._textures and self._scene_key is not None:
            from testbed.camera import static_cache

            # No seed changes a texture: a renderer of the same camera and scene in this process drew it.
            self._textures[marker_id] = static_cache.memo(
                ("texture", self._scene_key, marker_id, static_cache.digest_of(self.shapes.robot(marker_id))),
                lambda: self._draw_texture(marker_id))
        if marker_id not in self._textures:
            self._textures[marker_id] = self._draw_texture(marker_id)
        return self._textures[marker_id]

    def _draw_texture(self, marker_id: int) -> tuple[np.ndarray, float]:
        """The texture of :meth:`marker_texture`, rasterised."""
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
        texture.flags.writeable = False  # shared by the renderers of this process (static_cache.memo)
        return texture, c

    def _card_rects(self) -> np.ndarray:
        """Regions (L, 4) [row0, row1, col0, col1) of the landmarks' cards, lens blur included."""
        cam = self.camera
        reach = self._margin + 2
        rects = []
        for lm in self.scene.landmarks:
            pts = np.vstack([place(np.asarray(polygon, dtype=float), lm.x, lm.y, lm.heading, 0.0)
                             for polygon, _ in self.shapes.landmark(lm.landmark_id)])
            px = self._project_floor(pts[:, :2])
            c0, r0 = np.floor(px.min(axis=0)).astype(int) - reach
            c1, r1 = np.ceil(px.max(axis=0)).astype(int) + reach + 1
            r0, r1 = max(r0, 0), min(r1, cam.height)
            c0, c1 = max(c0, 0), min(c1, cam.width)
            if r1 > r0 and c1 > c0:
                rects.append((r0, r1, c0, c1))
        return np.array(rects, dtype=np.int64).reshape(-1, 4)

    def noisy_background(self, frame_index: int) -> np.ndarray:
        """The background with the noise of pool frame ``frame_index % background_pool_size``:
        (H, W * C) uint8 (channels interleaved), gamma applied; drawn on first use and kept (read-only)."""
        slot = int(frame_index) % self.background_pool_size
        frame = self._pool[slot]
        if frame is None:
            frame = np.empty(self._out_shape, dtype=np.uint8)
            everything = np.array([[0, self.camera.height, 0, self.camera.width]], dtype=np.int64)
            # Pool frames read their noise at the offsets of negative indices: never a frame's own.
            self._finish(frame, self._background16.copy(), everything, -1 - slot)
            frame.flags.writeable = False
            self._pool[slot] = frame
        return frame

    def _landmark_cards(self, frame_index: int) -> np.ndarray:
        """The landmark cards' noisy pixels of landmark pool frame ``frame_index % LANDMARK_POOL_FRAMES``:
        flat uint8, card r (rows x cols * C of its region) at ``_card_offsets[r]``; drawn on first
        use and kept."""
        slot = int(frame_index) % LANDMARK_POOL_FRAMES
        cards = self._landmark_pool[slot]
        if cards is None:
            scratch = np.empty(self._out_shape, dtype=np.uint8)
            # The work frame is the background where the cards are, and stays so.
            self._finish(scratch, self._background16, self._landmark_rects, -(1 << 20) - slot)  # apart from the background pool's
            c = self.channels
            parts = [scratch[r0:r1, c0 * c:c1 * c].ravel() for r0, r1, c0, c1 in self._landmark_rect_list]
            cards = np.concatenate(parts) if parts else np.zeros(0, dtype=np.uint8)
            self._landmark_pool[slot] = cards
        return cards

    def _finish(self, out: np.ndarray, work: np.ndarray, rects: np.ndarray, frame_index: int) -> None:
        """Noise and gamma of ``rects`` (R, 4) of ``work`` into ``out`` (see :func:`finish_patches`)."""
        unit, offset, read, shot = self._noise_arguments(frame_index)
        finish_patches(out, work, self._background16, rects, unit, offset, read, shot, self._output_lut)

    def _noise_arguments(self, frame_index: int) -> tuple[np.ndarray, int, float, float]:
        """The noise kernels' (unit samples, offset, read_noise^2, shot_noise^2 / 255) of a frame."""
        noise = self._noise
        if noise is None:
            return _NO_NOISE, 0, 0.0, 0.0
        return (noise.unit_buffer, noise.offset(frame_index), self.effects.read_noise ** 2,
                self.effects.shot_noise ** 2 / 255.0)

    @property
    def camera_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The camera model as the compiled kernels take it: K (3,3), distortion (5,), R (3,3), t (3,)."""
        return self._camera_arrays

    # ------------------------------------------------------------------ per frame
    def marker_centres(self, poses: np.ndarray) -> np.ndarray:
        """True projections (N,2) px of the marker centres of robots at poses (N,3)."""
        poses = np.asarray(poses, dtype=float).reshape(-1, 3)
        pts = np.empty((len(poses), 3))
        pts[:, :2] = poses[:, :2]
        pts[:, 2] = self.marker_height
        return project_points(pts, *self._camera_arrays)

    def _texture_slot_array(self, ids: list[int]) -> np.ndarray:
        """Slots (N,) of the robots' textures in the texture stack, rasterising new IDs."""
        slots = self._texture_slots
        if any(i not in slots for i in ids):
            for i in ids:
                if i not in slots:
                    texture, _ = self.marker_texture(i)
                    slots[i] = len(slots)
                    planes = texture.reshape(texture.shape[0], texture.shape[1], self.channels).transpose(2, 0, 1)
                    shaped = pad_texture(planes)
                    reach = np.array([[texture_reach(plane) for plane in shaped]])
                    self._texture_stack = (shaped[None] if len(self._texture_stack) == 0 else
                                           np.concatenate([self._texture_stack, shaped[None]]))
                    self._texture_reach = np.concatenate([self._texture_reach, reach])
        return np.array([slots[i] for i in ids], dtype=np.int64)

    def render(self, poses_start: np.ndarray, poses_end: np.ndarray, ids, frame_index: int = 0) -> np.ndarray:
        """One image of robots moving from ``poses_start`` to ``poses_end`` (N,3) during the exposure.

        Args:
            poses_start, poses_end: true poses (N,3) [x, y, heading] at exposure start and end.
            ids: marker IDs (N,).
            frame_index: selects the noise realisation (same index, same noise).

        Returns:
            (H, W) or (H, W, 3) uint8, a new array.

        The frame is a copy of a prepared noisy background (pool frame ``frame_index`` modulo
        :attr:`background_pool_size`), the landmark cards of landmark pool frame ``frame_index``
        modulo LANDMARK_POOL_FRAMES, and fresh noise drawn for this frame index in every robot's
        patch: whole-frame work per frame is that one copy (none with :attr:`recycle_frames`:
        only the last robots' patches are copied back).
        """
        return self.render_with_markers(poses_start, poses_end, ids, frame_index)[0]

    def render_with_markers(self, poses_start: np.ndarray, poses_end: np.ndarray, ids,
                            frame_index: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`render`, and the robots' mid-exposure poses (N,3), the true pixels of their
        marker centres (N,2) and whether those lie in the image (N,) bool, from the same compiled
        pass: with fewer than PARALLEL_MIN_ROBOTS robots whose patches do not overlap, a frame is
        one compiled call (:func:`~testbed.camera.compositing.render_frame`), so a thread
        rendering frames leaves the GIL to the others for nearly all of its time and takes it
        back once."""
        start = np.asarray(poses_start, dtype=float).reshape(-1, 3)
        end = np.asarray(poses_end, dtype=float).reshape(-1, 3)
        ids = np.asarray(ids, dtype=int).reshape(-1)
        if not (len(start) == len(end) == len(ids)):
            raise ValueError(f"poses_start {start.shape}, poses_end {end.shape} and ids {ids.shape} "
                             "must describe the same N robots")
        pool_frame = self.noisy_background(frame_index)
        cards = self._landmark_cards(frame_index)
        slot = int(frame_index) % self.background_pool_size
        out, whole, restore, kept = self._output_frame(slot)
        unit, offset, read, shot = self._noise_arguments(frame_index)
        n = len(ids)
        if n >= PARALLEL_MIN_ROBOTS:
            mid, centres, inside, rects = self._draw_crowded(out, pool_frame, whole, restore, cards, start, end, ids,
                                                             frame_index)
        elif n:
            slots, half, list_order = self._robot_slots(ids)
            k_mat, dist, rot, tvec = self._camera_arrays
            if self._last_start.shape != start.shape:
                self._last_start, self._last_end = np.empty_like(start), np.empty_like(end)
                self._last_ids_array, self._last_valid = np.empty_like(ids), False
            (drawn, overlap, counts, lo, hi, hulls, hull_sizes, maps, rects, mid, centres,
             inside) = render_frame(
                out, pool_frame, whole, restore, cards, self._landmark_rects, self._card_offsets, self._work16,
                self._background16, self._side, self._gain_white2d, self._texture_stack, self._texture_reach, slots,
                list_order, start, end, ids, half, k_mat, dist, rot, tvec, self._body_circle, self.marker_height,
                self.top_height, self._texel, self._margin, self.camera.width, self.camera.height,
                self.effects.motion_blur, self.scene.body.radius / self._texel, BLUR_STEP_PX, MAX_SUBPOSES,
                self._blur_taps, SUBROWS, self._last_start, self._last_end, self._last_ids_array,
                self._last_valid, self._layer_capacity, self._layer_alpha, self._layer_colour, unit, offset,
                read, shot, self._output_lut)
            if drawn:
                self._last_valid = True
            else:  # overlapping patches (painter's order first), or a patch larger than the layer store
                order = self._painter_order(start, end, lo, hi) if overlap else list_order
                reuse, capacity = self._reusable_layers(start, end, ids, lo, hi)
                self._draw_frame(out, pool_frame, whole, restore, cards, slots, order, counts, lo, hi, hulls,
                                 hull_sizes, maps, reuse, capacity, rects, unit, offset, read, shot)
        else:
            slots, order, counts, lo, hi, hulls, hull_sizes, maps, rects, reuse = self._no_robots
            mid, centres, inside = np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0, dtype=bool)
            self._draw_frame(out, pool_frame, whole, restore, cards, slots, order, counts, lo, hi, hulls, hull_sizes,
                             maps, reuse, 0, rects, unit, offset, read, shot)
        if kept is not None:  # the frame is now its pool frame but in the cards and these rects
            kept[1], kept[2] = slot, rects
        image = out.reshape(self.camera.height, self.camera.width, 3) if self.channels == 3 else out
        if self.effects.jpeg_quality > 0:
            image = jpeg_roundtrip(image, self.effects.jpeg_quality)
        return image, mid, centres, inside

    def _output_frame(self, slot: int) -> tuple[np.ndarray, bool, np.ndarray, list | None]:
        """``(out, whole, restore, kept)``: the frame (H, W * C) uint8 to draw pool slot ``slot``'s
        frame into, whether it must be copied whole from the pool frame, else the rectangles
        (R, 4) to copy back, and its entry in the kept frames (None if not kept)."""
        if not self.recycle_frames:
            return np.empty(self._out_shape, dtype=np.uint8), True, self._no_rects, None
        frames = self._frames
        for kept in frames:
            # kept[3]: the count when only the list holds the frame (taken when it was made, the
            # same way); any array, view or buffer of the frame alive elsewhere adds to it.
            if kept[1] == slot and sys.getrefcount(kept[0]) == kept[3]:
                restore = kept[2]
                kept[1] = -1  # unknown until drawn (a failed draw leaves it so)
                return kept[0], False, restore, kept
        if len(frames) >= max(RECYCLED_FRAMES, self.background_pool_size + 2):
            # all held (e.g. snapshots keep frames): the oldest is let go
            frames.pop(0)
        kept = [np.empty(self._out_shape, dtype=np.uint8), -1, self._no_rects, 0]
        kept[3] = sys.getrefcount(kept[0])
        frames.append(kept)
        return kept[0], True, self._no_rects, kept

    def _draw_frame(self, out, pool_frame, whole, restore, cards, slots, order, counts, lo, hi, hulls, hull_sizes,
                    maps, reuse, capacity, rects, unit, offset, read, shot) -> None:
        draw_frame(out, pool_frame, whole, restore, cards, self._landmark_rects, self._card_offsets, self._work16,
                   self._background16, self._side, self._gain_white2d, self._texture_stack, self._texture_reach, slots,
                   order, counts, lo, hi, hulls, hull_sizes, maps, self._blur_taps, SUBROWS, reuse, capacity,
                   self._layer_alpha, self._layer_colour, rects, unit, offset, read, shot, self._output_lut)

    def _robot_slots(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Texture slots (N,), texture centre indices (N,) and list order (N,) of the robots ``ids``."""
        key = ids.tobytes()
        if key != self._last_ids:  # the loop draws the same robots frame after frame
            slots = self._texture_slot_array(ids.tolist())
            half = np.full(len(ids), (self._texture_stack.shape[2] - 2 * TEXTURE_PAD - 1) / 2.0)
            self._last_ids, self._last_slots = key, (slots, half, np.arange(len(ids), dtype=np.int64))
        return self._last_slots

    def _painter_order(self, start, end, lo, hi) -> np.ndarray:
        """Painter's order: a near robot's body hides the side of a far one, never the reverse."""
        mid = start[:, :2] + 0.5 * (end[:, :2] - start[:, :2])
        return np.asarray(painter_order(self._camera_centre, mid, lo, hi), dtype=np.int64)

    def _draw_crowded(self, out, pool_frame, whole, restore, cards, start, end, ids, frame_index):
        """Many robots: their layers drawn on two threads (see :meth:`_draw_robots`); returns the
        markers' truth (:func:`mid_exposure_markers`) and the rects (R, 4) drawn."""
        c = self.channels
        if whole:
            out[:] = pool_frame
        else:
            for r0, r1, c0, c1 in restore.tolist():
                out[r0:r1, c0 * c:c1 * c] = pool_frame[r0:r1, c0 * c:c1 * c]
        for r, (r0, r1, c0, c1) in enumerate(self._landmark_rect_list):
            a, b = self._card_offsets[r], self._card_offsets[r + 1]
            out[r0:r1, c0 * c:c1 * c] = cards[a:b].reshape(r1 - r0, (c1 - c0) * c)
        rects = self._draw_robots(start, end, ids)
        if len(rects):
            self._finish(out, self._work16, rects, frame_index)
        k_mat, dist, rot, tvec = self._camera_arrays
        return (*mid_exposure_markers(start, end, k_mat, dist, rot, tvec, self.marker_height, self.camera.width,
                                      self.camera.height), rects)

    def reserve_layer_store(self, robots: int) -> None:
        """Room in the layer store for ``robots`` patches of a robot seen from straight above,
        with its lens blur and some 24 px of motion in the exposure: a store that must grow is a
        frame the compiled frame (:func:`render_frame`) does not draw. The images are the same
        whatever the store's size."""
        side = int(math.ceil(2.5 * self.scene.body.radius / self._texel)) + 2 * self._margin + 28
        capacity = side * side
        if capacity > self._layer_capacity or robots * capacity > self._layer_alpha.size:
            self._layer_capacity = max(capacity, self._layer_capacity)
            self._layer_alpha = np.empty(robots * self._layer_capacity, dtype=np.float32)
            self._layer_colour = np.empty((self.channels, robots * self._layer_capacity), dtype=np.float32)
            self._last_valid = False  # (the layers kept are gone with the old store)

    def _reusable_layers(self, start, end, ids, lo, hi) -> tuple[np.ndarray, int]:
        """Which robots' layers (N,) bool can be laid again as drawn last frame (same ID at the same
        place in the list, the same start and end poses: the layer is a function of these), and
        the layer store's room per robot (grown, and then nothing reused, when a patch needs more)."""
        sizes = np.maximum(hi - lo, 0).prod(axis=1)
        need = int(sizes.max()) if len(sizes) else 0
        valid = self._last_valid and self._last_start.shape == start.shape
        if need > self._layer_capacity or len(ids) * self._layer_capacity > self._layer_alpha.size:
            self._layer_capacity = max(need, self._layer_capacity)
            self._layer_alpha = np.empty(len(ids) * self._layer_capacity, dtype=np.float32)
            self._layer_colour = np.empty((self.channels, len(ids) * self._layer_capacity), dtype=np.float32)
            valid = False
        if valid:
            reuse = ((self._last_ids_array == ids) & (self._last_start == start).all(axis=1)
                     & (self._last_end == end).all(axis=1))
        else:
            reuse = np.zeros(len(ids), dtype=np.bool_)
        self._last_start, self._last_end, self._last_ids_array = start.copy(), end.copy(), ids.copy()
        self._last_valid = True
        return reuse, self._layer_capacity

    def _draw_robots(self, start: np.ndarray, end: np.ndarray, ids: np.ndarray) -> np.ndarray:
        """Draw many robots into the noise-free work frame; return their patches (R, 4) [row0, row1,
        col0, col1), the regions that get fresh noise."""
        slots, half, list_order = self._robot_slots(ids)
        k_mat, dist, rot, tvec = self._camera_arrays
        counts, lo, hi, hulls, hull_sizes, maps, rects, overlap = frame_geometry(
            start, end, half, k_mat, dist, rot, tvec, self._body_circle, self.marker_height, self.top_height,
            self._texel, self._margin, self.camera.width, self.camera.height, self.effects.motion_blur,
            self.scene.body.radius / self._texel, BLUR_STEP_PX, MAX_SUBPOSES, self._no_rects)
        order = self._painter_order(start, end, lo, hi) if overlap else list_order
        # Crowded frames: the layers (the costly part, compiled code without the GIL) are drawn on
        # two threads, half of the robots each; laying them stays in painter's order on this one,
        # so the image is the same.
        sizes = np.maximum(hi[:, 0] - lo[:, 0], 0) * np.maximum(hi[:, 1] - lo[:, 1], 0)
        offsets = np.zeros(len(ids) + 1, dtype=np.int64)
        np.cumsum(sizes, out=offsets[1:])
        alpha = np.empty(offsets[-1], dtype=np.float32)
        colour = np.empty((self.channels, offsets[-1]), dtype=np.float32)
        # A robot whose ID and start and end poses are those of the last crowded frame has the
        # layer it had then (a layer is a function of these alone): it is copied, not drawn.
        robots = np.arange(len(ids), dtype=np.int64)
        last = self._crowd_last
        if last is not None and last[0].shape == ids.shape:
            last_ids, last_start, last_end, last_offsets, last_alpha, last_colour = last
            reuse = (last_ids == ids) & (last_start == start).all(axis=1) & (last_end == end).all(axis=1)
            for i in np.flatnonzero(reuse).tolist():
                a, b, a0 = offsets[i], offsets[i + 1], last_offsets[i]
                alpha[a:b] = last_alpha[a0:a0 + b - a]
                colour[:, a:b] = last_colour[:, a0:a0 + b - a]
            robots = robots[~reuse]
        common = (self._texture_stack, self._texture_reach, slots, counts, lo, hi, hulls, hull_sizes, maps,
                  self._blur_taps, SUBROWS, offsets, alpha, colour)
        other = _layer_pool().submit(robot_layers, robots[1::2], *common)
        robot_layers(robots[0::2], *common)
        other.result()
        self._crowd_last = (ids.copy(), start.copy(), end.copy(), offsets, alpha, colour)
        composite_layers(self._work16, self._side, self._gain_white2d, order, lo, hi, offsets, alpha, colour)
        return rects
