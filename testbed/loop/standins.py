"""Light stand-ins for the camera + localiser and for the robots, selectable from the command line.

``IdealVision`` (``--vision ideal``) skips images: detections are the true poses at mid-exposure
plus Gaussian noise and random misses, with the scenario's camera timing. It isolates the
controller from localisation effects and runs in milliseconds.

``KinematicRobots`` (``--robots kinematic``) moves unicycles with exact arcs from whole wheel
steps/s, applying each command after the scenario's link latency, without protocol bytes. It
isolates the controller from the serial stack.
"""

from __future__ import annotations

import heapq

import numpy as np

from testbed.loop.drive import epuck1_rates, steps_to_vw
from testbed.loop.ideal_detections import ideal_detections
from testbed.loop.observations import Observation
from testbed.loop.scenario import Scenario, link_latencies
from testbed.robots.firmware import quantised_per_robot
from testbed.robots.kinematics import RobotGeometry, integrate_arcs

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

    ``send_all(steps)`` -> (sent, applied) times; ``poses_at(t)`` -> (N, 3).
    Walls stop robots (the body stays inside the arena); contacts between bodies are counted.
    """

    name = "kinematic"

    def __init__(self, scenario: Scenario, clock, initial: np.ndarray, rng: np.random.Generator,
                 geometry: RobotGeometry | None = None) -> None:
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
        self.poses = np.array(initial, dtype=float)
        self.steps = np.zeros((self.n, 2), dtype=np.int64)
        self.t = 0.0
        self._pending: list[tuple[float, int, int, int, int]] = []
        self._count = 0
        self.wall_contacts = np.zeros(self.n, dtype=bool)
        self.touching = np.zeros((self.n, self.n), dtype=bool)
        self.collisions = 0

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
        for i in range(self.n):
            if np.isfinite(applied[i]):
                self._count += 1
                heapq.heappush(self._pending, (applied[i], self._count, i, int(steps[i, 0]), int(steps[i, 1])))
        return sent, applied

    def set_time_origin(self, t0: float) -> None:
        """Take and report times on the run's clock (the clock's time minus ``t0``)."""
        self.t0 = float(t0)

    def stop_all(self, t: float) -> None:
        """Zero every wheel at time t (an emergency stop acts at once)."""
        self.poses_at(t)
        self._pending.clear()
        self.steps[:] = 0

    def poses_at(self, t: float) -> np.ndarray:
        while self._pending and self._pending[0][0] <= t:
            t_apply, _, i, left, right = heapq.heappop(self._pending)
            self._integrate(t_apply)
            self.steps[i] = (left, right)
        self._integrate(t)
        return self.poses.copy()

    def _integrate(self, t: float) -> None:
        dt = t - self.t
        if dt <= 0:
            return
        rates = np.where(self._quantised[:, None], epuck1_rates(self.steps), self.steps)
        vw = steps_to_vw(rates, self.geometry)
        moved = integrate_arcs(self.poses, vw[:, 0], vw[:, 1], dt)
        clipped = np.clip(moved[:, :2], -self.half, self.half)
        self.wall_contacts = np.any(clipped != moved[:, :2], axis=1)
        moved[:, :2] = clipped
        self.poses = moved
        self.t = t
        if self.n > 1:
            d = np.hypot(*(self.poses[:, None, :2] - self.poses[None, :, :2]).transpose(2, 0, 1))
            touching = d < 2 * self.body
            np.fill_diagonal(touching, False)
            self.collisions += int(np.count_nonzero(np.triu(touching & ~self.touching)))
            self.touching = touching

    @property
    def applied_steps(self) -> np.ndarray:
        return self.steps.copy()
