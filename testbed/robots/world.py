"""The emulated world: N differential-drive robots in a walled arena, in the arena frame.

Arena frame (shared by every part of the testbed): origin at the arena centre, x to the right
and y up as seen from above, heading counter-clockwise from +x; metres and radians. The paper's
arena is 1.0 m x 1.0 m, so x, y lie in [-0.5, 0.5].

Each robot's motion is a list of segments of constant wheel speeds, one per command the
firmware applied. A pose at any time is computed from the segment that holds it, in closed
form (:func:`~testbed.robots.kinematics.integrate_arc`), so the result does not depend on how
often or in which order the world is asked. Poses may be asked for at any time from a few
seconds in the past (``history``) onwards; a command applied by a firmware at time ``t`` starts
a new segment at ``t``.

Walls stop robots: a segment whose arc would take the body through a wall is integrated in
small sub-steps with the body held inside the arena (it slides along the wall and keeps
turning), and the contact is reported.

Robots that come close to each other are handed to a rigid-body engine
(:class:`~testbed.robots.contact_physics.ContactPhysics`, pymunk) for as long as they stay close:
their bodies never overlap, a pushed robot slides or stalls against its wheels' grip on the
floor, and walls act through the same engine. Their step counters keep counting what the motors
turn, so a blocked robot's wheels slip on the floor as on the real robot. While no two robots
are within a few millimetres of touching (checked from a bound on how fast the gaps can close,
so at almost no cost) every robot stays on its exact arcs, and the world is the same, to the
last bit, as without contact physics. During a contact the poses of the robots in it are those
of the engine's steps (``ContactParameters.step``), interpolated between steps.

Events from the outside (bytes arriving at a firmware over a link) are processed by the world
in time order before it answers for a later time: see :meth:`World.add_event_source`.
"""

from __future__ import annotations

import bisect
import math
import random
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from testbed.errors import ConfigurationError
from testbed.robots.contact_physics import ContactParameters, near_pairs
from testbed.robots.kinematics import RobotGeometry, arc_bounding_box, integrate_arc

#: A contact ends when the bodies' gap exceeds this (m): the engine keeps touching bodies a few
#: micrometres apart or overlapping, and a pair rolling along each other must not flicker.
CONTACT_RELEASE = 0.0005
#: A contact starts at a gap below this (m): the engine's tolerated overlap is 0.01 mm.
CONTACT_START = 0.00002
#: Robots from which the robot-robot contact check runs over arrays (the same pairs as the loop,
#: which is faster for a few robots).
VECTOR_PAIRS = 10
#: Pairs further apart than two radii plus this (m) are bounded by the fastest robot's speed
#: alone, so the check stays cheap for many robots.
_LOOKOUT = 0.3
#: Engine steps between two checks of which robots the contact engine must hold.
CHECK_EVERY = 5


@dataclass(frozen=True)
class Arena:
    """A rectangular arena centred on the origin; width along x, height along y (m)."""

    width: float = 1.0
    height: float = 1.0

    def __post_init__(self) -> None:
        if not (self.width > 0 and self.height > 0):
            raise ConfigurationError(
                f"arena size must be positive, got width={self.width!r}, height={self.height!r} (m)"
            )

    def centre_limits(self, body_radius: float) -> tuple[float, float]:
        """Largest |x| and |y| the centre of a round robot of ``body_radius`` can reach."""
        return 0.5 * self.width - body_radius, 0.5 * self.height - body_radius


@dataclass(frozen=True)
class WheelNoise:
    """Ground-speed errors; the step counters still follow the motors exactly.

    relative_std: each applied command scales each wheel's ground speed by ``1 + N(0, std)``.
    slip: fraction of the wheel's rim speed lost on the floor (0 = none), always.
    """

    relative_std: float = 0.0
    slip: float = 0.0

    def __post_init__(self) -> None:
        if not self.relative_std >= 0:
            raise ConfigurationError(f"wheel noise relative_std must be >= 0, got {self.relative_std!r}")
        if not 0 <= self.slip < 1:
            raise ConfigurationError(f"wheel slip must be in [0, 1), got {self.slip!r}")


@dataclass(frozen=True)
class Contact:
    """The start of a contact: ``kind`` is "wall" (``other`` is None) or "robot"."""

    time: float
    kind: str
    robot: int
    other: int | None = None


class EventSource(Protocol):
    """Something that changes the world at known future times (a link delivering bytes).

    ``next_time`` is the time of its next event (inf if none); an attribute rather than a
    method because the World reads it for every source before every event.
    """

    next_time: float

    def process_next_event(self) -> None: ...


class _Segment:
    """Constant wheel speeds from ``t0`` on; pose and step counts at ``t0``."""

    __slots__ = ("t0", "x", "y", "th", "v", "w", "rate_l", "rate_r", "steps_l", "steps_r",
                 "_safe_until", "_sub_t", "_sub_pose", "sample_t", "samples", "sample_v")

    def __init__(self, t0, x, y, th, v, w, rate_l, rate_r, steps_l, steps_r, physics=False):
        self.t0 = t0
        self.x, self.y, self.th = x, y, th
        self.v, self.w = v, w
        self.rate_l, self.rate_r = rate_l, rate_r
        self.steps_l, self.steps_r = steps_l, steps_r
        self._safe_until = t0  # the arc up to here is known to stay inside the arena
        self._sub_t = None     # last sub-stepped time and pose (walls only)
        self._sub_pose = None
        # in contact: the engine's poses at its step times, from t0 on (None: an exact arc)
        self.sample_t = [t0] if physics else None
        self.samples = [(x, y, th)] if physics else None
        self.sample_v = [(0.0, 0.0, 0.0)] if physics else None  # velocity at the last sample


class World:
    """N robots' true poses (N, 3) [x, y, heading] in the arena frame, with exact kinematics.

    Parameters
    ----------
    initial_poses: (N, 3) starting poses (m, m, rad).
    geometry: the robots' :class:`RobotGeometry` (one for all robots).
    arena: :class:`Arena`; ``None`` for no walls.
    noise: optional :class:`WheelNoise` on ground speed.
    seed: seed of the noise generator (each robot draws from its own stream).
    start_time: time of ``initial_poses`` (s).
    history: how far back (s) poses stay available for :meth:`poses_at`.
    wall_substep: sub-step (s) used only while a robot presses against a wall.
    contact: :class:`ContactParameters` of the rigid-body contacts; ``None`` lets robots pass
        through each other (contacts are still reported).
    """

    def __init__(self, initial_poses, geometry: RobotGeometry | None = None,
                 arena: Arena | None = Arena(), noise: WheelNoise | None = None, seed: int = 0,
                 start_time: float = 0.0, history: float = 10.0, wall_substep: float = 0.005,
                 contact: ContactParameters | None = ContactParameters()):
        poses = np.asarray(initial_poses, dtype=float)
        if poses.ndim != 2 or poses.shape[1] != 3 or poses.shape[0] < 1:
            raise ConfigurationError(
                f"initial_poses must be an (N, 3) array of [x, y, heading], got shape {poses.shape}"
            )
        if not np.all(np.isfinite(poses)):
            raise ConfigurationError("initial_poses contain NaN or infinite values")
        self.geometry = geometry or RobotGeometry()
        self.arena = arena
        self.noise = noise or WheelNoise()
        self.history = float(history)
        self.wall_substep = float(wall_substep)
        if arena is not None:
            lim_x, lim_y = arena.centre_limits(self.geometry.body_radius)
            if lim_x <= 0 or lim_y <= 0:
                raise ConfigurationError("arena is smaller than one robot; make it larger")
            self._limits = (lim_x, lim_y)
            for i, (x, y, _) in enumerate(poses):
                if abs(x) > lim_x + 1e-12 or abs(y) > lim_y + 1e-12:
                    raise ConfigurationError(
                        f"robot {i + 1} starts at ({x:.3f}, {y:.3f}) m, outside the arena "
                        f"(its centre must satisfy |x| <= {lim_x:.3f}, |y| <= {lim_y:.3f}); "
                        "move it inside or enlarge the arena"
                    )
        else:
            self._limits = None
        self.n_robots = poses.shape[0]
        self.time = float(start_time)
        self._metres_per_step = self.geometry.metres_per_step
        self._ground_scale = self._metres_per_step * (1.0 - self.noise.slip)
        self._noise_std = self.noise.relative_std
        self._inverse_axle = 1.0 / self.geometry.axle_length
        self._rngs = [random.Random(f"{seed}-wheels-{i}") for i in range(self.n_robots)]
        self._tracks: list[list[_Segment]] = [
            [_Segment(self.time, float(x), float(y), float(th), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)]
            for x, y, th in poses
        ]
        self._starts: list[list[float]] = [[self.time] for _ in range(self.n_robots)]
        self._sources: list[EventSource] = []
        self.contacts: list[Contact] = []
        #: Called as ``listener(robot, t, left, right)`` whenever a robot's motor rates change
        #: (e.g. to record when each command really took effect).
        self.wheel_listeners: list = []
        #: Filled by :func:`testbed.robots.emulation.make_emulated_fleet`: robot i's parts.
        self.firmwares: list = []
        self.links: list = []
        self._active: set[tuple] = set()
        self._pose_cache: tuple | None = None  # (t, poses) of the last poses asked for
        self._touch2 = (2.0 * self.geometry.body_radius + CONTACT_START) ** 2
        self._release2 = (2.0 * self.geometry.body_radius + CONTACT_RELEASE) ** 2
        self._pair_indices = None  # (N, i, j) of every pair, for the vectorised contact check
        # contact physics: the engine is made on the first near contact (pymunk loads then)
        self.contact = contact
        self._physics = None
        self._t_grid = self.time          # the engine's steps lie on t_grid + k * step
        self._resolved = self.time        # contacts are resolved up to here
        self._checked_at = self.time      # time of the last check of every pair's gap
        self._safe_until = -math.inf      # no pair can come within the margin before this
        # per robot: its fastest |v| since the check; and the near pairs (i, j, gap) then. Plain
        # lists: read for a robot at a time at every command, where NumPy's per-call cost is the most
        self._speed_bound: list[float] = [0.0] * self.n_robots
        self._pairs: tuple[list, list, list] = ([], [], [])
        self._far_gap = _LOOKOUT          # gap of every pair not listed above, at least
        self._resolving = False
        self._steps_to_check = 0          # engine steps until the next check of who it holds

    # -- events ------------------------------------------------------------------------------

    def add_event_source(self, source: EventSource) -> None:
        """Register a source (e.g. a link) whose events must happen before later queries."""
        self._sources.append(source)

    def process_next_event(self, until: float) -> bool:
        """Process the earliest pending event if it is due at or before ``until``."""
        best = None
        best_t = until
        for source in self._sources:
            te = source.next_time
            if te <= best_t:
                best, best_t = source, te
        if best is None:
            return False
        best.process_next_event()
        return True

    def process_events_until(self, t: float) -> None:
        """Process every pending event due at or before ``t``, in time order."""
        sources = self._sources
        while True:  # process_next_event(t) written out: called for every byte message
            best = None
            best_t = t
            for source in sources:
                te = source.next_time
                if te <= best_t:
                    best, best_t = source, te
            if best is None:
                return
            best.process_next_event()

    # -- time --------------------------------------------------------------------------------

    def advance_to(self, t: float) -> None:
        """Process events up to ``t``, move the world's time to ``t`` and record new contacts.

        Times are never moved backwards (an earlier ``t`` is ignored, like the clocks).
        """
        t = float(t)
        self.process_events_until(t)
        if t > self.time:
            self.time = t
        self._resolve(self.time)
        self._detect_contacts(self.time)

    def poses(self) -> np.ndarray:
        """True poses at the world's time, (N, 3) [x, y, heading]; heading is continuous (not wrapped)."""
        return self.poses_at(self.time)

    def poses_at(self, t: float) -> np.ndarray:
        """True poses at time ``t``, (N, 3). ``t`` may lie up to ``history`` s in the past.

        Pending events before ``t`` are processed first, so the answer is final.
        """
        if self._sources:
            self.process_events_until(t)
        return np.array(self._poses_list(t))

    def _poses_list(self, t: float) -> list:
        """Every robot's pose at ``t`` as tuples; the last answer is kept until a robot's wheels
        change (the loop asks for contacts and poses at the same time)."""
        if t > self._resolved:
            self._resolve(t)
        cached = self._pose_cache
        if cached is not None and cached[0] == t:
            return cached[1]
        poses = [self._pose_in(self._segment(i, t), t) for i in range(self.n_robots)]
        self._pose_cache = (t, poses)
        return poses

    def pose_of(self, robot: int, t: float) -> tuple[float, float, float]:
        """One robot's pose at ``t`` without processing events (used by firmware sensors)."""
        return self._pose(robot, t)

    def wheel_steps(self, robot: int, t: float) -> tuple[float, float]:
        """Motor positions (steps, float, since start) of one robot's (left, right) wheels at ``t``."""
        seg = self._segment(robot, t)
        dt = t - seg.t0
        return seg.steps_l + seg.rate_l * dt, seg.steps_r + seg.rate_r * dt

    def turn_rate(self, robot: int, t: float) -> float:
        """One robot's heading rate (rad/s, counter-clockwise positive) at ``t`` (its gyro's z)."""
        return self._segment(robot, t).w

    def wheel_rates(self, t: float | None = None) -> np.ndarray:
        """Motor rates (N, 2) in steps/s [left, right] in force at ``t`` (default: world time)."""
        t = self.time if t is None else t
        return np.array([[s.rate_l, s.rate_r] for s in (self._segment(i, t) for i in range(self.n_robots))])

    # -- motor interface (the firmware side) ------------------------------------------------

    def set_wheel_rates(self, robot: int, t: float, left: float, right: float) -> float:
        """Set one robot's motor rates (steps/s) from time ``t`` on; returns the time used.

        This is the firmware's motor interface (the protocol boundary, hence steps/s). A ``t``
        before the robot's last change is moved to that change (commands never reorder).
        """
        self._pose_cache = None
        if self.contact is not None:
            if t < self._resolved:
                if self._physics:
                    t = self._resolved  # contacts are resolved up to here: act from now on
                else:
                    self._safe_until = -math.inf  # check every gap again at the next step
            elif t > self._resolved:
                if not self._physics and t <= self._safe_until and not self._resolving:
                    self._resolved = t  # what _resolve(t) does while no pair can come close
                else:
                    self._resolve(t)
        track = self._tracks[robot]
        last = track[-1]
        if t < last.t0:
            t = last.t0
        x, y, th = self._pose_in(last, t)
        dt = t - last.t0
        steps_l = last.steps_l + last.rate_l * dt
        steps_r = last.steps_r + last.rate_r * dt
        scale = self._ground_scale
        v_l = left * scale
        v_r = right * scale
        std = self._noise_std
        if std > 0:
            rng = self._rngs[robot]
            v_l *= 1.0 + rng.gauss(0.0, std)
            v_r *= 1.0 + rng.gauss(0.0, std)
        v = 0.5 * (v_r + v_l)
        w = (v_r - v_l) * self._inverse_axle
        in_contact = self._physics is not None and robot in self._physics
        seg = _Segment(t, x, y, th, v, w, float(left), float(right), steps_l, steps_r)
        if in_contact:
            # the engine's poses go on in the same list: the new rates act from its next step
            seg.sample_t, seg.samples, seg.sample_v = last.sample_t, last.samples, last.sample_v
            self._physics.drive(robot, v, w)
        elif self.contact is not None and abs(v) > self._speed_bound[robot]:
            if self._physics:
                self._steps_to_check = 0  # faster than the engine's last check allowed for
            else:
                self._raise_speed_bound(robot, abs(v))
        if self.wheel_listeners:
            for listener in self.wheel_listeners:
                listener(robot, t, left, right)
        starts = self._starts[robot]
        if t == last.t0:
            track[-1] = seg
        else:
            track.append(seg)
            starts.append(t)
            # Forget segments older than the history, in batches (up to twice the history is
            # kept) so that the cost per command stays constant.
            if starts[0] < t - 2.0 * self.history and len(starts) > 8:
                horizon = (self.time if self.time > t else t) - self.history
                cut = bisect.bisect_right(starts, horizon) - 1
                if cut > 0:
                    del track[:cut]
                    del starts[:cut]
        return t

    def set_wheel_velocities(self, robot: int, t: float, v_left: float, v_right: float) -> float:
        """Like :meth:`set_wheel_rates` but with wheel rim speeds in m/s."""
        mps = self._metres_per_step
        return self.set_wheel_rates(robot, t, v_left / mps, v_right / mps)

    # -- contacts ----------------------------------------------------------------------------

    def active_contacts(self) -> set[tuple]:
        """Contacts at the world's time: ("wall", i) and ("robot", i, j) tuples with i < j."""
        return set(self._active)

    def _detect_contacts(self, t: float) -> None:
        poses = self._poses_list(t)
        active: set[tuple] = set()
        if self._limits is not None:
            lim_x, lim_y = self._limits
            for i, (x, y, _) in enumerate(poses):
                if abs(x) >= lim_x - 1e-9 or abs(y) >= lim_y - 1e-9:
                    active.add(("wall", i))
        touch2 = self._touch2
        release2 = self._release2
        was = self._active
        if self.n_robots >= VECTOR_PAIRS:
            self._robot_contacts_vectorised(poses, was, active)
        else:
            for i in range(self.n_robots):
                xi, yi, _ = poses[i]
                for j in range(i + 1, self.n_robots):
                    dx = poses[j][0] - xi
                    dy = poses[j][1] - yi
                    d2 = dx * dx + dy * dy
                    if d2 < touch2 or (d2 < release2 and ("robot", i, j) in was):
                        active.add(("robot", i, j))
        if active == self._active:
            return
        for key in sorted(active - self._active):
            if key[0] == "wall":
                self.contacts.append(Contact(t, "wall", key[1]))
            else:
                self.contacts.append(Contact(t, "robot", key[1], key[2]))
        self._active = active

    def _robot_contacts_vectorised(self, poses: list, was: set, active: set) -> None:
        """The pair loop of :meth:`_detect_contacts` over NumPy arrays (many robots): the same
        differences and squared distances, element by element, so the same pairs."""
        n = self.n_robots
        if self._pair_indices is None or self._pair_indices[0] != n:
            self._pair_indices = (n, *np.triu_indices(n, 1))  # (i, j) in the loop's order
        _, i, j = self._pair_indices
        xy = np.array(poses)  # (N, 3)
        dx = xy[j, 0] - xy[i, 0]
        dy = xy[j, 1] - xy[i, 1]
        d2 = dx * dx + dy * dy
        for k in np.flatnonzero(d2 < self._touch2).tolist():
            active.add(("robot", int(i[k]), int(j[k])))
        if was:
            for k in np.flatnonzero((d2 >= self._touch2) & (d2 < self._release2)).tolist():
                key = ("robot", int(i[k]), int(j[k]))
                if key in was:
                    active.add(key)

    # -- contact physics ---------------------------------------------------------------------

    @property
    def in_contact_physics(self) -> list[int]:
        """Robots (0-based) the rigid-body engine is moving now."""
        return sorted(self._physics.members) if self._physics is not None else []

    def _resolve(self, t: float) -> None:
        """Resolve contacts up to ``t``: exact arcs while no pair can come close, engine steps
        for the robots near a contact otherwise."""
        if self.contact is None or t <= self._resolved or self._resolving:
            return
        self._resolving = True
        try:
            while self._resolved < t:
                if not self._physics:
                    if t <= self._safe_until:
                        self._resolved = t
                        return
                    tc = max(self._resolved, self._safe_until)
                    self._resolved = tc
                    if self._check_gaps(tc):
                        continue
                if not self._physics_step(t):
                    return
        finally:
            self._resolving = False

    def _state_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Every robot's (N, 2) position and (N,) speed bound at ``t`` (t <= the last segment)."""
        xy = np.empty((self.n_robots, 2))
        speed = np.empty(self.n_robots)
        physics = self._physics
        for i, track in enumerate(self._tracks):
            seg = track[-1]
            if physics is not None and i in physics:
                x, y, _ = physics.pose(i)
                # a pushed robot may move faster than its wheels turn
                speed[i] = max(abs(seg.v), physics.speed(i))
            else:
                x, y, _ = self._pose_in(seg, t)
                speed[i] = abs(seg.v)
            xy[i] = x, y
        return xy, speed

    def _near(self, xy: np.ndarray, speed: np.ndarray) -> tuple:
        """Pairs within the look-out, their gaps beyond the margin and the time each needs to
        close it at the robots' speed bounds."""
        diameter = 2.0 * self.geometry.body_radius
        i, j, d = near_pairs(xy, diameter + _LOOKOUT)
        gap = d - diameter - self.contact.margin
        closing = speed[i] + speed[j]
        with np.errstate(divide="ignore", invalid="ignore"):
            reach = np.where(closing > 0, gap / closing, np.where(gap > 0, np.inf, -np.inf))
        return i, j, gap, reach

    def _check_gaps(self, tc: float) -> bool:
        """Check every pair at ``tc`` (no robot in the engine); returns True when none can come
        close within one engine step (then ``_safe_until`` says until when)."""
        xy, speed = self._state_at(tc)
        i, j, gap, reach = self._near(xy, speed)
        h = self.contact.step
        close = reach <= h
        if np.any(close):
            self._enter_physics(np.unique(np.concatenate([i[close], j[close]])), tc)
            return False
        self._checked_at = tc
        self._speed_bound = speed.tolist()
        self._pairs = (i.tolist(), j.tolist(), gap.tolist())
        fastest = float(speed.max()) if len(speed) else 0.0
        far = (_LOOKOUT - self.contact.margin) / (2.0 * fastest) if fastest > 0 else math.inf
        self._safe_until = tc + min(float(reach.min()) if len(reach) else math.inf, far)
        return True

    def _raise_speed_bound(self, robot: int, speed: float) -> None:
        """Robot ``robot`` now moves faster than the bound of the last check: shorten the time
        its pairs are known to stay apart."""
        bound = self._speed_bound
        bound[robot] = speed
        tc = self._checked_at
        until = self._safe_until
        # the pairs of this robot: the least time to close their gaps at the bounds (the same
        # divisions as over arrays, so the same bits)
        least = None
        for a, b, gap in zip(*self._pairs):
            if a == robot or b == robot:
                reach = gap / (bound[a] + bound[b])
                if least is None or reach < least:
                    least = reach
        if least is not None:
            until = min(until, tc + least)
        far = (_LOOKOUT - self.contact.margin) / (2.0 * max(bound))
        self._safe_until = min(until, tc + far)

    def _physics_engine(self):
        if self._physics is None:
            from testbed.robots.contact_physics import ContactPhysics

            p = self.contact
            if p.axle_length != self.geometry.axle_length:
                p = ContactParameters(**{**p.__dict__, "axle_length": self.geometry.axle_length})
            half = None if self.arena is None else (0.5 * self.arena.width, 0.5 * self.arena.height)
            self._physics = ContactPhysics(self.geometry.body_radius, half, p)
        return self._physics

    def _enter_physics(self, robots, t: float) -> None:
        self._steps_to_check = 0
        physics = self._physics_engine()
        for robot in robots:
            robot = int(robot)
            if robot in physics:
                continue
            track = self._tracks[robot]
            last = track[-1]
            x, y, th = self._pose_in(last, t)
            dt = t - last.t0
            seg = _Segment(t, x, y, th, last.v, last.w, last.rate_l, last.rate_r,
                           last.steps_l + last.rate_l * dt, last.steps_r + last.rate_r * dt, physics=True)
            seg.sample_v[0] = (last.v * math.cos(th), last.v * math.sin(th), last.w)
            self._replace_last(robot, seg)
            physics.add(robot, (x, y, th), last.v, last.w)
        self._pose_cache = None

    def _leave_physics(self, robots, t: float) -> None:
        physics = self._physics
        for robot in robots:
            track = self._tracks[robot]
            last = track[-1]
            x, y, th = physics.remove(robot)
            dt = t - last.t0
            seg = _Segment(t, x, y, th, last.v, last.w, last.rate_l, last.rate_r,
                           last.steps_l + last.rate_l * dt, last.steps_r + last.rate_r * dt)
            self._replace_last(robot, seg)
        self._pose_cache = None

    def _replace_last(self, robot: int, seg: _Segment) -> None:
        track = self._tracks[robot]
        if seg.t0 == track[-1].t0:
            track[-1] = seg
        else:
            track.append(seg)
            self._starts[robot].append(seg.t0)

    def _physics_step(self, t: float) -> bool:
        """One engine step from the resolved time to the next point of the step grid, if that is
        not after ``t`` (returns False otherwise); robots join and leave the engine at its start.

        The engine only ever takes whole steps of the grid (its solver wants a steady step),
        except the first step after robots join off the grid; so its result does not depend on
        when poses are asked for. A command to a robot in the engine acts from the next step.
        """
        tk = self._resolved
        h = self.contact.step
        k = math.floor((tk - self._t_grid) / h + 1e-9) + 1
        t_next = self._t_grid + k * h
        if t_next > t:
            return False
        physics = self._physics
        if self._steps_to_check <= 0:
            # the engine holds, for the next CHECK_EVERY steps, every robot that could come close
            # to another within them at the speed bounds (a faster command checks again at once)
            xy, speed = self._state_at(tk)
            i, j, _, reach = self._near(xy, speed)
            close = reach <= h * CHECK_EVERY
            near = set(np.concatenate([i[close], j[close]]).tolist())
            leaving = [r for r in physics.members if r not in near]
            if leaving:
                self._leave_physics(leaving, tk)
            joining = [r for r in near if r not in physics]
            if joining:
                self._enter_physics(joining, tk)
            self._speed_bound = speed.tolist()
            self._steps_to_check = CHECK_EVERY
            if not physics.members:
                self._safe_until = -math.inf  # every pair is checked again before the arcs go on
                return True
        self._steps_to_check -= 1
        physics.step(t_next - tk)
        for robot in physics.members:
            seg = self._tracks[robot][-1]
            seg.sample_t.append(t_next)
            seg.samples.append(physics.pose(robot))
            seg.sample_v[0] = physics.velocity(robot)
        self._resolved = t_next
        self._pose_cache = None
        return True

    # -- internals ---------------------------------------------------------------------------

    def _segment(self, robot: int, t: float) -> _Segment:
        track = self._tracks[robot]
        if t >= track[-1].t0:
            return track[-1]
        starts = self._starts[robot]
        k = bisect.bisect_right(starts, t) - 1
        if k < 0:
            raise ConfigurationError(
                f"time {t:.6f} s is before the oldest kept state of robot {robot} "
                f"({starts[0]:.6f} s); poses are kept for history={self.history} s"
            )
        return track[k]

    def _pose(self, robot: int, t: float) -> tuple[float, float, float]:
        if t > self._resolved:
            self._resolve(t)
        return self._pose_in(self._segment(robot, t), t)

    def _pose_in(self, seg: _Segment, t: float) -> tuple[float, float, float]:
        dt = t - seg.t0
        if dt <= 0.0:
            return seg.x, seg.y, seg.th
        if seg.sample_t is not None:
            return _interpolate(seg, t)
        if self._limits is None or t <= seg._safe_until:
            return integrate_arc(seg.x, seg.y, seg.th, seg.v, seg.w, dt)
        lim_x, lim_y = self._limits
        reach = abs(seg.v) * dt  # the arc stays within this distance of its start
        if abs(seg.x) + reach <= lim_x and abs(seg.y) + reach <= lim_y:
            return integrate_arc(seg.x, seg.y, seg.th, seg.v, seg.w, dt)
        if seg._sub_t is None:
            x0, x1, y0, y1 = arc_bounding_box(seg.x, seg.y, seg.th, seg.v, seg.w, dt)
            if x0 >= -lim_x and x1 <= lim_x and y0 >= -lim_y and y1 <= lim_y:
                seg._safe_until = t
                return integrate_arc(seg.x, seg.y, seg.th, seg.v, seg.w, dt)
        return self._pose_against_walls(seg, t, lim_x, lim_y)

    def _pose_against_walls(self, seg: _Segment, t: float, lim_x: float, lim_y: float):
        """Sub-step the arc, holding the body inside the arena (it slides along walls).

        Sub-steps sit on a grid anchored at the segment start, so any query order gives the
        same poses; as soon as the rest of the arc is clear of the walls it is taken whole.
        """
        h = self.wall_substep
        v, w = seg.v, seg.w
        if seg._sub_t is not None and seg._sub_t <= t:
            tk, (x, y, th) = seg._sub_t, seg._sub_pose
        else:
            tk, x, y, th = seg.t0, seg.x, seg.y, seg.th
        k = int(round((tk - seg.t0) / h))
        clamped = tk > seg.t0
        while True:
            if not clamped:
                x0, x1, y0, y1 = arc_bounding_box(x, y, th, v, w, t - tk)
                if x0 >= -lim_x and x1 <= lim_x and y0 >= -lim_y and y1 <= lim_y:
                    seg._sub_t, seg._sub_pose = tk, (x, y, th)
                    return integrate_arc(x, y, th, v, w, t - tk)
            t_next = seg.t0 + (k + 1) * h
            if t_next > t:
                break
            x, y, th = integrate_arc(x, y, th, v, w, t_next - tk)
            cx = -lim_x if x < -lim_x else (lim_x if x > lim_x else x)
            cy = -lim_y if y < -lim_y else (lim_y if y > lim_y else y)
            clamped = cx != x or cy != y
            x, y = cx, cy
            tk = t_next
            k += 1
        seg._sub_t, seg._sub_pose = tk, (x, y, th)
        if t > tk:
            x, y, th = integrate_arc(x, y, th, v, w, t - tk)
            x = min(max(x, -lim_x), lim_x)
            y = min(max(y, -lim_y), lim_y)
        return x, y, th


def _interpolate(seg: _Segment, t: float) -> tuple[float, float, float]:
    """Pose at ``t`` of a segment moved by the contact engine: linear between its steps."""
    ts = seg.sample_t
    if t >= ts[-1]:
        # beyond the engine's last step (the next one is not due yet): at its last velocity
        x, y, th = seg.samples[-1]
        vx, vy, w = seg.sample_v[0]
        dt = t - ts[-1]
        return x + vx * dt, y + vy * dt, th + w * dt
    k = bisect.bisect_right(ts, t) - 1
    t0, t1 = ts[k], ts[k + 1]
    (x0, y0, a0), (x1, y1, a1) = seg.samples[k], seg.samples[k + 1]
    f = (t - t0) / (t1 - t0)
    return x0 + f * (x1 - x0), y0 + f * (y1 - y0), a0 + f * (a1 - a0)
