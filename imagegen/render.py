"""Ray-cast rendering of a scene of E-puck robots and floor landmarks (independent of testbed.camera).

World frame: the arena frame, x right, y away from the viewer, z up, metres; the floor is z = 0.
Camera frame: OpenCV's (x right in the image, y down, z along the optical axis); pixel centres
at integer coordinates. Lens: pinhole K with Brown distortion (k1, k2, p1, p2, k3 as OpenCV
orders them); a pixel ray is found by inverting the distortion by fixed-point iteration.

Each pixel near an object (landmark card, robot, cable) is super-sampled ``supersample``^2
times and every sample is ray-cast against the objects (nearest hit wins): a robot is a
cylinder of radius ``body_radius`` and height ``body_height`` whose top carries its printed
card (rotated to its heading) inside a top ring of its own reflectance; its side is shaded
darker than its top; the floor around it has a soft contact shadow. Pixels away from all
objects see only the smooth floor and are sampled once at their centre. A robot may be given
several poses over the exposure (motion blur): its samples are then shaded once per pose and
averaged. Then: optics (Gaussian lens blur on the linear image), vignetting, sensor (shot
noise of a full well, read noise, clipping), gamma encoding, 8-bit rounding and optionally JPEG.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from imagegen import sheets


#: Decay length (m) of the contact shadow around a robot's foot.
SHADOW_WIDTH = 0.007


@dataclass
class Lens:
    """Intrinsics of the camera: image size (px), K entries (px) and distortion (5,)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: np.ndarray = field(default_factory=lambda: np.zeros(5))

    @property
    def camera_matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def distort(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Normalised undistorted (x, y) -> normalised distorted coordinates (Brown model)."""
        k1, k2, p1, p2, k3 = self.distortion
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return xd, yd

    def undistort(self, xd: np.ndarray, yd: np.ndarray, iterations: int = 40) -> tuple[np.ndarray, np.ndarray]:
        """Normalised distorted -> undistorted coordinates: fixed-point iteration of the Brown model."""
        if not np.any(self.distortion):
            return xd, yd
        k1, k2, p1, p2, k3 = self.distortion
        x, y = xd.copy(), yd.copy()
        for _ in range(iterations):
            x_old = x
            r2 = x * x + y * y
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
            dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
            x = (xd - dx) / radial
            y = (yd - dy) / radial
            if np.max(np.abs(x - x_old)) < 1e-11:  # (1e-8 px)
                break
        return x, y

    def pixels_to_normalised(self, u, v):
        return self.undistort((u - self.cx) / self.fx, (v - self.cy) / self.fy)


@dataclass
class Pose:
    """Camera placement: rotation (3, 3) whose columns are the camera axes in the world, centre (3,) m."""

    rotation: np.ndarray
    centre: np.ndarray

    @classmethod
    def looking_at(cls, target: np.ndarray, height: float, tilt_deg: float, tilt_azimuth_deg: float,
                   roll_deg: float) -> "Pose":
        """A camera ``height`` m above the floor, its optical axis tilted ``tilt_deg`` from straight
        down towards the azimuth ``tilt_azimuth_deg`` (world, from +x), turned ``roll_deg`` about its
        axis, looking at the floor point ``target`` (2,)."""
        # straight down, image x along world x, image y along world -y
        base = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
        roll = np.radians(roll_deg)
        rz = np.array([[np.cos(roll), -np.sin(roll), 0], [np.sin(roll), np.cos(roll), 0], [0, 0, 1.0]])
        a = np.radians(tilt_azimuth_deg)
        axis = np.array([-np.sin(a), np.cos(a), 0.0])  # tilting about it moves the view towards azimuth a
        t = np.radians(tilt_deg)
        kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        rt = np.eye(3) + np.sin(t) * kx + (1 - np.cos(t)) * kx @ kx
        rotation = rt @ rz @ base
        z_axis = rotation[:, 2]
        s = height / -z_axis[2]
        centre = np.array([target[0], target[1], 0.0]) - s * z_axis
        return cls(rotation, centre)

    def world_to_camera(self, points: np.ndarray) -> np.ndarray:
        return (points - self.centre) @ self.rotation


def project(lens: Lens, pose: Pose, points: np.ndarray) -> np.ndarray:
    """Pixels (..., 2) of world points (..., 3), with distortion."""
    pc = pose.world_to_camera(points)
    x, y = pc[..., 0] / pc[..., 2], pc[..., 1] / pc[..., 2]
    xd, yd = lens.distort(x, y)
    return np.stack([lens.fx * xd + lens.cx, lens.fy * yd + lens.cy], axis=-1)


@dataclass
class Robot:
    """An E-puck: poses (T, 3) x, y, heading over the exposure (T = 1: still), printed ID, colours."""

    poses: np.ndarray
    marker_id: int
    top_reflectance: float = 0.3
    side_reflectance: float = 0.4


@dataclass
class Cable:
    """A dark cable (a cylinder of ``radius``) along the segment ``start``-``end`` (3,) m."""

    start: np.ndarray
    end: np.ndarray
    radius: float = 0.0015
    reflectance: float = 0.08


@dataclass
class Scene:
    """What is in front of the camera, and the light."""

    robots: list[Robot]
    landmarks: list[tuple[int, float, float, float]]  # (id, x, y, rotation rad)
    cables: list[Cable] = field(default_factory=list)
    floor_reflectance: float = 0.45
    floor_texture: float = 0.04  # relative amplitude of smooth floor variation
    floor_seed: int = 0
    paper: float = 0.88  # reflectance of the printed white
    ink: float = 0.05  # reflectance of the printed black
    body_radius: float = 0.035
    body_height: float = 0.053
    side_light: float = 0.45  # light on the vertical sides relative to the top
    shadow: float = 0.3  # depth of the contact shadow at the robot's foot
    light_gradient: tuple[float, float] = (0.0, 0.0)  # relative change of light per metre in x, y


@dataclass
class Sensor:
    """Optics and sensor: lens blur sigma (px), vignetting (relative loss in the corners), light
    level (1 = the exposure the camera was set for), full well (e-), read noise (e-), gamma,
    JPEG quality (0: none)."""

    blur_sigma: float = 0.7
    vignetting: float = 0.2
    light: float = 1.0
    white_level: float = 0.85  # linear signal of paper white at light 1 (the camera's exposure)
    full_well: float = 8000.0
    read_noise: float = 4.0
    gamma: float = 2.2
    jpeg_quality: int = 0


class _FloorTexture:
    """Smooth floor variation: a few random plane waves of 5-30 cm wavelength."""

    def __init__(self, seed: int, amplitude: float):
        rng = np.random.default_rng(seed)
        self.k = rng.uniform(2 * np.pi / 0.3, 2 * np.pi / 0.05, 6) * np.exp(1j * rng.uniform(0, 2 * np.pi, 6))
        self.phase = rng.uniform(0, 2 * np.pi, 6)
        self.amplitude = amplitude / np.sqrt(len(self.phase))

    def __call__(self, x, y):
        out = np.ones_like(x)
        for k, p in zip(self.k, self.phase):
            out += self.amplitude * np.cos(k.real * x + k.imag * y + p)
        return out


def _bbox(lens: Lens, pose: Pose, points: np.ndarray, pad: float = 2.0):
    px = project(lens, pose, points)
    if np.any(pose.world_to_camera(points)[..., 2] <= 0):
        return None
    u0, v0 = np.floor(px.min(axis=0) - pad).astype(int)
    u1, v1 = np.ceil(px.max(axis=0) + pad).astype(int)
    u0, v0 = max(u0, 0), max(v0, 0)
    u1, v1 = min(u1, lens.width - 1), min(v1, lens.height - 1)
    if u1 < u0 or v1 < v0:
        return None
    return u0, v0, u1, v1


def _circle_points(cx, cy, r, z, n=24):
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.column_stack([cx + r * np.cos(a), cy + r * np.sin(a), np.full(n, z)])


class Renderer:
    """Renders :class:`Scene` s through one lens and pose."""

    def __init__(self, lens: Lens, pose: Pose, supersample: int = 4):
        self.lens, self.pose, self.ss = lens, pose, int(supersample)

    # ---------------------------------------------------------------- rays
    def _rays(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        x, y = self.lens.pixels_to_normalised(u, v)
        d = np.stack([x, y, np.ones_like(x)], axis=-1) @ self.pose.rotation.T
        return d

    # ---------------------------------------------------------------- shading
    def _floor(self, scene: Scene, d: np.ndarray, texture: _FloorTexture, robots_at: list[np.ndarray],
               near: dict):
        """Radiance factor (N,) (reflectance x light) of the floor where rays d (N, 3) meet it, and
        the ray parameters (N,) of the hits; ``near`` maps ("landmark", k) / ("robot", k) to the
        sample indices inside that object's image box."""
        c = self.pose.centre
        t = -c[2] / d[:, 2]
        p = c + t[:, None] * d
        refl = scene.floor_reflectance * texture(p[:, 0], p[:, 1])
        # outside the arena (1 m square plus a 5 cm wall footprint) a darker surround
        outside = (np.abs(p[:, 0]) > 0.55) | (np.abs(p[:, 1]) > 0.55)
        refl = np.where(outside, 0.6 * refl, refl)
        for k, (lid, lx, ly, rot) in enumerate(scene.landmarks):
            idx = near.get(("landmark", k))
            if idx is None or not len(idx):
                continue
            tex = sheets.card("landmark", lid)
            rel = p[idx, :2] - (lx, ly)
            inside = np.hypot(rel[:, 0], rel[:, 1]) <= tex.radius
            if inside.any():
                cr, sr = np.cos(-rot), np.sin(-rot)
                local = np.column_stack([cr * rel[inside, 0] - sr * rel[inside, 1], sr * rel[inside, 0] + cr * rel[inside, 1]])
                refl[idx[inside]] = scene.ink + (scene.paper - scene.ink) * tex.sample(local)
        for k, xy in enumerate(robots_at):
            idx = near.get(("robot", k))
            if idx is None or not len(idx):
                continue
            dist = np.hypot(p[idx, 0] - xy[0], p[idx, 1] - xy[1])
            out = dist > scene.body_radius
            refl[idx[out]] *= 1 - scene.shadow * np.exp(-(dist[out] - scene.body_radius) / SHADOW_WIDTH)
        return refl * self._light(scene, p), t

    @staticmethod
    def _light(scene: Scene, p: np.ndarray) -> np.ndarray:
        gx, gy = scene.light_gradient
        return np.maximum(0.05, 1.0 + gx * p[:, 0] + gy * p[:, 1])

    def _shade(self, scene: Scene, d: np.ndarray, texture: _FloorTexture, step: int, near: dict) -> np.ndarray:
        """Radiance factor (N,) of rays d (N, 3) with each robot at its pose number ``step``."""
        c = self.pose.centre
        poses = [r.poses[min(step, len(r.poses) - 1)] for r in scene.robots]
        value, depth = self._floor(scene, d, texture, [q[:2] for q in poses], near)
        h, rb = scene.body_height, scene.body_radius
        for k, (robot, q) in enumerate(zip(scene.robots, poses)):
            sel = near.get(("robot", k))
            if sel is None or not len(sel):
                continue
            ds = d[sel]
            # top: the plane z = h within the body radius
            t_top = (h - c[2]) / ds[:, 2]
            p = c + t_top[:, None] * ds
            rel = p[:, :2] - q[:2]
            rr = np.hypot(rel[:, 0], rel[:, 1])
            top = (rr <= rb) & (t_top > 0) & (t_top < depth[sel])
            if top.any():
                tex = sheets.card("robot", robot.marker_id)
                cr, sr = np.cos(-q[2]), np.sin(-q[2])
                it = np.flatnonzero(top)
                rel_t = rel[it]
                local = np.column_stack([cr * rel_t[:, 0] - sr * rel_t[:, 1], sr * rel_t[:, 0] + cr * rel_t[:, 1]])
                on_card = rr[it] <= tex.radius
                refl = np.full(len(it), robot.top_reflectance)
                if on_card.any():
                    refl[on_card] = scene.ink + (scene.paper - scene.ink) * tex.sample(local[on_card])
                value[sel[it]] = refl * self._light(scene, p[it])
                depth[sel[it]] = t_top[it]
            # side: the cylinder's wall between 0 and h, where the top was not hit
            ox, oy = c[0] - q[0], c[1] - q[1]
            a = ds[:, 0] ** 2 + ds[:, 1] ** 2
            b = 2 * (ox * ds[:, 0] + oy * ds[:, 1])
            cc = ox * ox + oy * oy - rb * rb
            disc = b * b - 4 * a * cc
            hit = (disc > 0) & ~top
            if hit.any():
                ih = np.flatnonzero(hit)
                t1 = (-b[ih] - np.sqrt(disc[ih])) / (2 * a[ih])
                z = c[2] + t1 * ds[ih, 2]
                ok = (z >= 0) & (z <= h) & (t1 > 0) & (t1 < depth[sel[ih]])
                ih, t1 = ih[ok], t1[ok]
                if len(ih):
                    ps = c + t1[:, None] * ds[ih]
                    normal = (ps[:, :2] - q[:2]) / rb
                    # light from above and a little from one side
                    lam = scene.side_light * (0.75 + 0.25 * normal @ np.array([0.6, 0.8]))
                    value[sel[ih]] = robot.side_reflectance * lam * self._light(scene, ps)
                    depth[sel[ih]] = t1
        for k, cable in enumerate(scene.cables):
            sel = near.get(("cable", k))
            if sel is None or not len(sel):
                continue
            ds = d[sel]
            # closest approach of each ray to the cable's axis
            w0 = c - cable.start
            u = cable.end - cable.start
            length = np.linalg.norm(u)
            u = u / length
            norm = np.linalg.norm(ds, axis=1)
            dn = ds / norm[:, None]
            b = dn @ u
            dd = dn @ w0
            e = w0 @ u
            denom = np.maximum(1 - b * b, 1e-12)
            s = (b * e - dd) / denom  # along the ray (unit)
            tc = (e - b * dd) / denom  # along the cable
            gap = np.linalg.norm(w0 + s[:, None] * dn - tc[:, None] * u, axis=1)
            t_ray = s / norm
            hit = (gap <= cable.radius) & (tc >= 0) & (tc <= length) & (t_ray < depth[sel])
            value[sel[hit]] = cable.reflectance * (0.6 + 0.4 * (1 - gap[hit] / cable.radius))
            depth[sel[hit]] = t_ray[hit]
        return value

    def _object_boxes(self, scene: Scene) -> dict:
        """{(kind, index): (u0, v0, u1, v1)} image boxes (px, inclusive) of the objects in view."""
        lens, pose = self.lens, self.pose
        boxes = {}
        for k, (lid, lx, ly, _) in enumerate(scene.landmarks):
            r = sheets.card("landmark", lid).radius
            boxes[("landmark", k)] = _bbox(lens, pose, _circle_points(lx, ly, r * 1.05, 0.0))
        for k, robot in enumerate(scene.robots):
            pts = np.vstack([np.vstack([_circle_points(q[0], q[1], scene.body_radius * 1.05, scene.body_height),
                                        _circle_points(q[0], q[1], scene.body_radius + 3.5 * SHADOW_WIDTH, 0.0)])
                             for q in robot.poses])
            boxes[("robot", k)] = _bbox(lens, pose, pts)
        for k, cable in enumerate(scene.cables):
            a = np.linspace(0, 1, 16)[:, None]
            pts = cable.start + a * (cable.end - cable.start)
            boxes[("cable", k)] = _bbox(lens, pose, np.vstack([pts + (0, 0, cable.radius), pts - (0, 0, cable.radius)]), 3.0)
        return {key: b for key, b in boxes.items() if b is not None}

    # ---------------------------------------------------------------- image
    def radiance(self, scene: Scene) -> np.ndarray:
        """(H, W) float64 linear radiance factor (reflectance x light) before optics and sensor."""
        lens = self.lens
        w, h = lens.width, lens.height
        texture = _FloorTexture(scene.floor_seed, scene.floor_texture)
        # The smooth floor at pixel centres, interpolated from a coarse grid of ray hits (the
        # floor varies over centimetres, tens of pixels).
        step = 8
        gu = np.arange(-step, w + 2 * step, step, dtype=float)
        gv = np.arange(-step, h + 2 * step, step, dtype=float)
        uu, vv = np.meshgrid(gu, gv)
        d = self._rays(uu.ravel(), vv.ravel())
        c = self.pose.centre
        t = -c[2] / d[:, 2]
        p = c + t[:, None] * d
        floor = (scene.floor_reflectance * texture(p[:, 0], p[:, 1]) * self._light(scene, p)).reshape(len(gv), len(gu))
        # grid node k sits at pixel (k - 1) step; map every pixel to its fractional node
        mu = np.ascontiguousarray(np.broadcast_to((np.arange(w) / step + 1.0)[None, :], (h, w)), np.float32)
        mv = np.ascontiguousarray(np.broadcast_to((np.arange(h) / step + 1.0)[:, None], (h, w)), np.float32)
        image = cv2.remap(floor.astype(np.float32), mu, mv, cv2.INTER_LINEAR).astype(np.float64)
        # the arena's edge is sharp: where it is, from the interpolated floor coordinates
        px = cv2.remap(p[:, 0].reshape(len(gv), len(gu)).astype(np.float32), mu, mv, cv2.INTER_LINEAR)
        py = cv2.remap(p[:, 1].reshape(len(gv), len(gu)).astype(np.float32), mu, mv, cv2.INTER_LINEAR)
        image[(np.abs(px) > 0.55) | (np.abs(py) > 0.55)] *= 0.6
        # the object regions, super-sampled
        boxes = self._object_boxes(scene)
        flagged = np.zeros((h, w), bool)
        for u0, v0, u1, v1 in boxes.values():
            flagged[v0:v1 + 1, u0:u1 + 1] = True
        pv, pu = np.nonzero(flagged)
        if not len(pu):
            return image
        ss = self.ss
        offsets = (np.arange(ss) + 0.5) / ss - 0.5
        ou, ov = np.meshgrid(offsets, offsets)
        su = (pu[:, None] + ou.ravel()[None, :]).ravel()
        sv = (pv[:, None] + ov.ravel()[None, :]).ravel()
        near = {}
        for key, (u0, v0, u1, v1) in boxes.items():
            near[key] = np.flatnonzero((su >= u0 - 0.5) & (su <= u1 + 0.5) & (sv >= v0 - 0.5) & (sv <= v1 + 0.5))
        d = self._rays(su, sv)
        steps = max(len(r.poses) for r in scene.robots) if scene.robots else 1
        value = self._shade(scene, d, texture, 0, near)
        if steps > 1:
            # samples near a moving robot: shaded once per pose over the exposure, averaged
            moving = np.zeros(len(su), bool)
            for k, robot in enumerate(scene.robots):
                if len(robot.poses) > 1:
                    moving[near[("robot", k)]] = True
            sub = np.flatnonzero(moving)
            position = np.full(len(su), -1)
            position[sub] = np.arange(len(sub))
            near_sub = {key: position[idx[moving[idx]]] for key, idx in near.items()}
            total = np.zeros(len(sub))
            for k in range(steps):
                total += self._shade(scene, d[sub], texture, k, near_sub)
            value[sub] = total / steps
        image[pv, pu] = value.reshape(-1, ss * ss).mean(axis=1)
        return image

    def render(self, scene: Scene, sensor: Sensor, rng: np.random.Generator) -> np.ndarray:
        """(H, W) uint8 grey frame."""
        linear = self.radiance(scene)
        if sensor.blur_sigma > 0:
            linear = cv2.GaussianBlur(linear, (0, 0), sensor.blur_sigma, borderType=cv2.BORDER_REFLECT)
        lens = self.lens
        if sensor.vignetting:
            u = (np.arange(lens.width) - lens.cx) / (0.5 * lens.width)
            v = (np.arange(lens.height) - lens.cy) / (0.5 * lens.height)
            r2 = (u[None, :] ** 2 + v[:, None] ** 2) / 2.0
            linear = linear * (1.0 - sensor.vignetting * r2)
        # exposure: paper white under the nominal light gives white_level of full scale
        signal = linear * (sensor.light * sensor.white_level / scene.paper)
        electrons = signal * sensor.full_well
        electrons = rng.poisson(np.maximum(electrons, 0.0)).astype(np.float64)
        electrons += rng.normal(0.0, sensor.read_noise, electrons.shape)
        out = np.clip(electrons / sensor.full_well, 0.0, 1.0) ** (1.0 / sensor.gamma)
        image = np.round(out * 255.0).astype(np.uint8)
        if sensor.jpeg_quality:
            ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(sensor.jpeg_quality)])
            image = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE)
        return image
