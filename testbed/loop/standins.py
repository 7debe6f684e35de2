"""Light stand-ins for the camera + localiser and for the robots, selectable from the command line.

``IdealVision`` (``--vision ideal``) skips images: detections are the true poses at mid-exposure
plus Gaussian noise and random misses, with the scenario's camera timing. It isolates the
controller from localisation effects and runs in milliseconds.

``KinematicRobots`` (``--robots kinematic``) moves unicycles with exact arcs from whole wheel
steps/s, applying each command after the scenario's link latency, without protocol bytes. It
isolates the controller from the serial stack.
"""

from __future__ import annotations

import math

import numpy as np

from testbed.loop.drive import epuck1_rates, steps_to_vw
from testbed.loop.ideal_detections import ideal_detections
from testbed.loop.observations import Observation
from testbed.loop.scenario import Scenario, link_latencies
from testbed.robots.firmware import quantised_per_robot
from testbed.robots.kinematics import RobotGeometry, integrate_arcs

#: Engine steps between two checks of which robots the contact engine must hold.
CHECK_EVERY = 5

#: A binary set-speed command: -'D', four bytes, the closing 0x00 (8N1 at 115200 baud).
COMMAND_BYTES = 6
BYTE_TIME = 10 / 115200


class CameraTiming:
    """A frame schedule as ``frame(k)`` -> (t_start, t_end, t_ready, dropped), frames in order.

    ``next_exposure`` is the camera's own (:class:`testbed.camera.timing.FrameSchedule`'s
    ``next`` or a synthetic camera's ``next_exposure``); :meth:`for_scenario` builds one from the
    scenario's camera entries for runs without images.
    """

    def __init__(self, next_exposure, keep: bool = False) -> None:
        self._next = next_exposure
        self.keep = keep
        self.exposures: dict[int, object] = {}  # with ``keep``: until the renderer takes them

    @classmethod
    def for_scenario(cls, scenario: Scenario, seed: int) -> "CameraTiming":
        from testbed.camera.timing import FrameSchedule, TimingModel

        c = scenario.camera
        model = TimingModel(fps=c.fps, exposure=c.exposure, latency=c.latency, latency_jitter=c.latency_jitter,
                            drop_rate=c.drop_rate)
        return cls(FrameSchedule(model, seed).next)

    def frame(self, k: int) -> tuple[float, float, float, bool]:
        exposure = self._next()
        if self.keep and not exposure.dropped:
            self.exposures[exposure.index] = exposure
        return exposure.t_start, exposure.t_end, exposure.t_ready, exposure.dropped


class IdealVision:
    """Detections = true poses at mid-exposure + noise; no image (``image`` is None).

    ``observe(k, t_exposure, poses_start, poses_end, timer)``: ``t_exposure`` is mid-exposure.
    """

    name = "ideal"

    def __init__(self, scenario: Scenario, rng: np.random.Generator) -> None:
        self.spec = scenario.vision
        self.n = scenario.n_robots
        self.rng = rng
        self._no_noise = np.zeros(3 * self.n)
        self._all_seen = np.ones(self.n, dtype=bool)

    def observe(self, k: int, t_exposure: float, poses_start: np.ndarray, poses_end: np.ndarray,
                stage_times: dict | None = None) -> Observation:
        v = self.spec
        n = self.n
        # the same draws as normal(0, s, (n, 2)) then normal(0, s, n), in one call
        if v.position_noise and v.heading_noise:
            noise = self.rng.standard_normal(3 * n)
        elif v.position_noise:
            noise = np.concatenate((self.rng.standard_normal(2 * n), self._no_noise[:n]))
        elif v.heading_noise:
            noise = np.concatenate((self._no_noise[:2 * n], self.rng.standard_normal(n)))
        else:
            noise = self._no_noise
        seen = self.rng.random(n) >= v.miss_rate if v.miss_rate else self._all_seen.copy()
        noisy = np.empty((n, 3))
        ideal_detections(poses_start, poses_end, noise, v.position_noise, v.heading_noise, seen, noisy)
        return Observation(t_exposure=t_exposure, poses=noisy, seen=seen, image=None)


class KinematicRobots:
    """Unicycles driven by whole wheel steps/s, each command applied after the link latency.

    ``send_all(steps)`` -> (sent, applied) times; ``poses_at(t)`` -> (N, 3) (times never go back:
    an earlier ``t`` gives the current poses).

    Each robot moves on the exact arc of its command from the time the command acts, in arrays
    over all robots, so a frame costs O(N) however many commands it holds. Robots that come
    within a few millimetres of each other or of a wall are handed to the rigid-body engine
    (:class:`testbed.robots.contact_physics.ContactPhysics`) while they stay there, as in the
    emulated world (``robots.contacts = "none"``: robots pass through each other and the walls
    only clip their centres). Whether a pair can come close is decided from a bound on every
    robot's wheel speed, commands still on their way included, so a check of every pair is only
    needed when the closest gap could have closed.
    """

    name = "kinematic"

    def __init__(self, scenario: Scenario, clock, initial: np.ndarray, rng: np.random.Generator,
                 geometry: RobotGeometry | None = None) -> None:
        from testbed.robots.contact_physics import ContactParameters

        self.clock = clock
        self.t0 = 0.0
        self.geometry = geometry or RobotGeometry(body_radius=scenario.robots.body_radius)
        self.link = scenario.link
        # (N,) bool: the e-puck1 family's step timer runs each command at a quantised rate
        self._quantised = quantised_per_robot(scenario.link.flavour, scenario.n_robots)
        self.latency = np.array(link_latencies(scenario.link, scenario.n_robots))
        self.rng = rng
        self.n = scenario.n_robots
        self.body = scenario.robots.body_radius
        self.half = np.array([scenario.arena.width / 2, scenario.arena.height / 2]) - self.body
        self._arena_half = (scenario.arena.width / 2, scenario.arena.height / 2)
        self.contact = ContactParameters() if scenario.robots.contacts == "rigid" else None
        initial = np.array(initial, dtype=float)
        # each robot's arc: pose at its start time, forward speed and turn rate
        self._seg_pose = initial.copy()
        self._seg_t = np.zeros(self.n)
        self._v = np.zeros(self.n)
        self._w = np.zeros(self.n)
        self.poses = initial.copy()
        self.steps = np.zeros((self.n, 2), dtype=np.int64)
        self.t = 0.0
        # commands on their way: times, order of sending, robot, left, right
        self._q_t = np.zeros(0)
        self._q_order = np.zeros(0, dtype=np.int64)
        self._q_robot = np.zeros(0, dtype=np.int64)
        self._q_steps = np.zeros((0, 2), dtype=np.int64)
        self._q_first = math.inf  # the earliest of their times
        self._count = 0
        self.wall_contacts = np.zeros(self.n, dtype=bool)
        self.collisions = 0
        self._touching: set = set()
        self._new_contacts: list = []
        # contact physics
        self._physics = None
        self._speed_cap = 0.0           # no wheel runs faster (m/s), commands on their way included
        self._checked_at = 0.0
        self._gap_at_check = math.inf   # smallest gap to another body or a wall then (m)
        self._safe_until = -math.inf
        self._steps_to_check = 0

    def send_all(self, steps: np.ndarray, t: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Robot i's command leaves after the bytes of the ones before it (115200 baud) and acts
        after its link latency; returns (sent (N,), applied (N,)) times (NaN: command lost)."""
        t0 = self.clock.now() - self.t0 if t is None else t
        sent = t0 + COMMAND_BYTES * BYTE_TIME * np.arange(self.n)
        latency = self.latency + (self.rng.normal(0.0, self.link.jitter, self.n) if self.link.jitter else 0.0)
        applied = sent + COMMAND_BYTES * BYTE_TIME + np.maximum(latency, 0.0)
        if self.link.loss:
            lost = self.rng.random(self.n) >= (1.0 - self.link.loss) ** COMMAND_BYTES
            applied[lost] = np.nan
        keep = np.flatnonzero(np.isfinite(applied))
        steps = np.asarray(steps)
        whole = np.trunc(steps[keep]).astype(np.int64)
        self._q_t = np.concatenate([self._q_t, applied[keep]])
        self._q_order = np.concatenate([self._q_order, self._count + np.arange(len(keep))])
        self._q_robot = np.concatenate([self._q_robot, keep])
        self._q_steps = np.concatenate([self._q_steps, whole])
        self._count += len(keep)
        # kept in the order the commands act (then in the order they were sent)
        order = np.lexsort((self._q_order, self._q_t))
        self._q_t, self._q_order = self._q_t[order], self._q_order[order]
        self._q_robot, self._q_steps = self._q_robot[order], self._q_steps[order]
        self._q_first = float(self._q_t[0]) if len(self._q_t) else math.inf
        if self.contact is not None and len(keep):
            fastest = float(np.abs(self._rates(whole, keep)).max()) * self.geometry.metres_per_step
            if fastest > self._speed_cap:
                self._speed_cap = fastest
                self._safe_until = min(self._safe_until, self._checked_at + self._horizon(self._gap_at_check))
        return sent, applied

    def set_time_origin(self, t0: float) -> None:
        """Take and report times on the run's clock (the clock's time minus ``t0``)."""
        self.t0 = float(t0)

    def stop_all(self, t: float) -> None:
        """Zero every wheel at time t (an emergency stop acts at once)."""
        self.poses_at(t)
        self._q_t = self._q_t[:0]
        self._q_order = self._q_order[:0]
        self._q_robot = self._q_robot[:0]
        self._q_steps = self._q_steps[:0]
        self._q_first = math.inf
        t = max(t, self.t)
        every = np.arange(self.n)
        self._apply(every, np.full(self.n, t), np.zeros((self.n, 2), dtype=np.int64))

    def poses_at(self, t: float) -> np.ndarray:
        if t > self.t:
            self._advance(t)
        return self.poses.copy()

    def new_contacts(self) -> list[tuple[float, int, int]]:
        """Robot-robot contacts begun since the last call: (t, robot a, robot b), numbered 1..N."""
        out, self._new_contacts = self._new_contacts, []
        return out

    @property
    def applied_steps(self) -> np.ndarray:
        return self.steps.copy()

    # -- motion ------------------------------------------------------------------------------

    def _rates(self, steps: np.ndarray, robots: np.ndarray) -> np.ndarray:
        """Motor rates (K, 2) steps/s the firmware runs for whole commands ``steps`` (K, 2)."""
        return np.where(self._quantised[robots, None], epuck1_rates(steps), steps)

    def _arc_poses(self, t: float, robots=None) -> np.ndarray:
        """Poses (K, 3) at ``t`` on the robots' arcs (all robots by default)."""
        sel = slice(None) if robots is None else robots
        moved = integrate_arcs(self._seg_pose[sel], self._v[sel], self._w[sel], t - self._seg_t[sel])
        if self.contact is None:  # with contacts, robots reach walls only in the engine
            np.clip(moved[:, :2], -self.half, self.half, out=moved[:, :2])
        return moved

    def _apply(self, robots: np.ndarray, times: np.ndarray, steps: np.ndarray) -> None:
        """Commands ``steps`` (K, 2) act on ``robots`` (K,, each once) at ``times`` (K,)."""
        pose = self._arc_poses_at(robots, times)
        vw = steps_to_vw(self._rates(steps, robots), self.geometry)
        physics = self._physics
        if physics is not None and len(physics):
            for k, i in enumerate(robots.tolist()):
                if i in physics:
                    physics.drive(i, vw[k, 0], vw[k, 1])
        self._seg_pose[robots] = pose
        self._seg_t[robots] = times
        self._v[robots] = vw[:, 0]
        self._w[robots] = vw[:, 1]
        self.steps[robots] = steps

    def _arc_poses_at(self, robots: np.ndarray, times: np.ndarray) -> np.ndarray:
        moved = integrate_arcs(self._seg_pose[robots], self._v[robots], self._w[robots], times - self._seg_t[robots])
        if self.contact is None:
            np.clip(moved[:, :2], -self.half, self.half, out=moved[:, :2])
        return moved

    def _apply_due(self, t: float) -> None:
        """Apply every command due at or before ``t``, in order (a robot's commands one by one)."""
        if t < self._q_first:
            return
        k = int(np.searchsorted(self._q_t, t, side="right"))
        order = np.arange(k)
        while len(order):
            robots = self._q_robot[order]
            _, first = np.unique(robots, return_index=True)
            first.sort()
            take = order[first]
            self._apply(self._q_robot[take], self._q_t[take], self._q_steps[take])
            rest = np.ones(len(order), dtype=bool)
            rest[first] = False
            order = order[rest]
        self._q_t, self._q_order = self._q_t[k:], self._q_order[k:]
        self._q_robot, self._q_steps = self._q_robot[k:], self._q_steps[k:]
        self._q_first = float(self._q_t.min()) if len(self._q_t) else math.inf

    def _advance(self, t: float) -> None:
        if self.contact is None:
            self._apply_due(t)
            self.t = t
            self.poses = self._arc_poses(t)
            self.wall_contacts = np.any(np.abs(self.poses[:, :2]) >= self.half, axis=1)
            self._count_touching(np.arange(self.n))
            return
        while self.t < t:
            if not self._physics:
                if t <= self._safe_until:
                    self._apply_due(t)
                    self.t = t
                    break
                tc = max(self.t, self._safe_until)
                self._apply_due(tc)
                self.t = tc
                if self._check(tc):
                    continue
            if not self._physics_step(t):
                break
        self._apply_due(t)
        self._update_poses(t)

    def _horizon(self, gap: float) -> float:
        """Time the smallest gap ``gap`` (m) needs to close to the margin at the speed bound."""
        if self._speed_cap <= 0:
            return math.inf
        return (gap - self.contact.margin) / (2.0 * self._speed_cap)

    def _gaps(self, xy: np.ndarray, look: float | None = None):
        """Near pairs (i, j, gap) closer than ``look`` (default: what the fastest robots close in
        half a second) and each robot's gap to the nearest wall (N,), metres."""
        from testbed.robots.contact_physics import near_pairs

        diameter = 2.0 * self.body
        if look is None:
            look = max(2.0 * self._speed_cap * 0.5, 4.0 * self.contact.margin)
        i, j, d = near_pairs(xy, diameter + look)
        wall = np.min(self.half - np.abs(xy), axis=1)
        return i, j, d - diameter, wall, look

    def _check(self, tc: float) -> bool:
        """Every pair and wall at ``tc``; True when nothing can come close within an engine step."""
        xy = self._arc_poses(tc)[:, :2]
        i, j, gap, wall, look = self._gaps(xy)
        near = self._near_robots(i, j, gap, wall)
        if len(near):
            self._enter(near, tc)
            return False
        smallest = min(float(gap.min()) if len(gap) else look, look, 2.0 * float(wall.min()))
        self._checked_at, self._gap_at_check = tc, smallest
        self._safe_until = tc + max(self._horizon(smallest), 0.0)
        return True

    def _near_robots(self, i, j, gap, wall) -> np.ndarray:
        reach = 2.0 * self._speed_cap * self.contact.step + self.contact.margin
        close = gap <= reach
        return np.unique(np.concatenate([i[close], j[close], np.flatnonzero(wall <= 0.5 * reach)]))

    def _engine(self):
        if self._physics is None:
            from testbed.robots.contact_physics import ContactParameters, ContactPhysics

            p = self.contact
            if p.axle_length != self.geometry.axle_length:
                p = ContactParameters(**{**p.__dict__, "axle_length": self.geometry.axle_length})
            self._physics = ContactPhysics(self.body, self._arena_half, p)
        return self._physics

    def _enter(self, robots: np.ndarray, t: float) -> None:
        self._steps_to_check = 0  # the next engine step decides who it holds
        physics = self._engine()
        robots = np.array([r for r in robots.tolist() if r not in physics], dtype=np.int64)
        if not len(robots):
            return
        pose = self._arc_poses_at(robots, np.full(len(robots), t))
        for k, i in enumerate(robots.tolist()):
            physics.add(i, pose[k], self._v[i], self._w[i])

    def _leave(self, robots: list, t: float) -> None:
        physics = self._physics
        for i in robots:
            self._seg_pose[i] = physics.remove(i)
            self._seg_t[i] = t

    def _physics_step(self, t: float) -> bool:
        """One engine step on the grid of ``contact.step`` if it ends by ``t``; robots join and
        leave the engine at its start (see :meth:`testbed.robots.world.World._physics_step`)."""
        h = self.contact.step
        tk = self.t
        t_next = (math.floor(tk / h + 1e-9) + 1) * h
        if t_next > t:
            return False
        self._apply_due(tk)
        physics = self._physics
        if self._steps_to_check <= 0:
            # which robots the engine must hold for the next CHECK_EVERY steps: those that could
            # touch a body or a wall within them at the speed bound
            members = np.fromiter(physics.members, dtype=np.int64, count=len(physics))
            xy = self._arc_poses(tk)[:, :2]
            if len(members):
                xy[members] = physics.states(members.tolist())[:, :2]
            reach = 2.0 * self._speed_cap * h * CHECK_EVERY + self.contact.margin
            i, j, gap, wall, _ = self._gaps(xy, 2.0 * reach)
            close = gap <= reach
            near = np.unique(np.concatenate([i[close], j[close], np.flatnonzero(wall <= 0.5 * reach)]))
            near_set = set(near.tolist())
            leaving = [r for r in members.tolist() if r not in near_set]
            if leaving:
                self._leave(leaving, tk)
            self._enter(near, tk)
            self._steps_to_check = CHECK_EVERY
            if not physics.members:
                self._safe_until = -math.inf
                return True
        self._steps_to_check -= 1
        # commands due inside the step act from its start for robots in the engine
        self._apply_due(t_next)
        physics.step(t_next - tk)
        self.t = t_next
        self._count_touching(np.fromiter(physics.members, dtype=np.int64, count=len(physics)))
        return True

    def _update_poses(self, t: float) -> None:
        poses = self._arc_poses(t)
        physics = self._physics
        if physics is not None and len(physics):
            members = list(physics.members)
            state = physics.states(members)
            poses[members] = state[:, :3] + state[:, 3:6] * (t - self.t)
        self.poses = poses
        self.wall_contacts = np.any(np.abs(poses[:, :2]) >= self.half - 1e-9, axis=1)
        self.t = max(self.t, t)

    def _count_touching(self, robots: np.ndarray) -> None:
        """Contacts among ``robots`` (the only ones that can touch) at the current time."""
        from testbed.robots.contact_physics import near_pairs
        from testbed.robots.world import CONTACT_RELEASE, CONTACT_START

        if len(robots) < 2:
            touching: set = set()
        else:
            if self._physics is not None and len(self._physics):
                xy = self._physics.states(robots.tolist())[:, :2]
            else:
                xy = self._arc_poses(self.t, robots)[:, :2]
            i, j, d = near_pairs(xy, 2 * self.body + CONTACT_RELEASE)
            a, b = robots[i], robots[j]
            lo, hi = np.minimum(a, b).tolist(), np.maximum(a, b).tolist()
            start = (d < 2 * self.body + CONTACT_START).tolist()
            # a contact starts when the bodies touch and lasts until they are clearly apart
            touching = {(p, q) for p, q, s in zip(lo, hi, start) if s or (p, q) in self._touching}
        for a, b in sorted(touching - self._touching):
            self._new_contacts.append((self.t, a + 1, b + 1))
        self.collisions += len(touching - self._touching)
        self._touching = touching
