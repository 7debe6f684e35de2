"""The Robotarium's ``Robotarium`` class, run by the testbed.

Same constructor arguments (``number_of_robots``, ``show_figure``, ``sim_in_real_time``,
``initial_conditions``), attributes (``time_step``, ``boundaries``, ``robot_diameter``,
``max_linear_velocity``, ``max_angular_velocity``, ...) and methods (``get_poses()`` -> 3xN,
``set_velocities(ids, dxu)`` with dxu 2xN [v, w], ``step()``, ``call_at_scripts_end()``) as the
Robotarium's simulator, in its coordinates. The difference: ``get_poses()`` returns what the
testbed's localiser saw in the newest processed camera frame, as old as the loop makes it, and
``step()`` hands the inputs to the loop, which sends them to the (emulated or real) E-pucks at its
next control period. Nothing here integrates the robots: they move by themselves.
"""

from __future__ import annotations

import math

import numpy as np

from testbed.robotarium import geometry as g
from testbed.robotarium.link import RobotariumSetup

#: The link of the run this process is in (set by :func:`testbed.robotarium.session.run_script`);
#: a Robotarium created without one starts a run of its own (:mod:`testbed.robotarium.standalone`).
_active_link = None


def default_initial_conditions(n: int) -> np.ndarray:
    """Initial poses 3xN as the Robotarium's simulator draws them when none are given
    (``rps.utilities.misc.generate_initial_conditions(N, spacing=0.2, width=2.5, height=1.5)``,
    from the user's installed Robotarium package; numpy's global random generator)."""
    try:
        from rps.utilities.misc import generate_initial_conditions
    except ImportError:
        generate_initial_conditions = None
    if generate_initial_conditions is not None:
        return np.asarray(generate_initial_conditions(n, spacing=0.2, width=2.5, height=1.5), dtype=float)
    # the same kind of draw without the package: distinct points of a 0.2 m grid, random headings
    spacing, width, height = 0.2, 2.5, 1.5
    cols, rows = int(width // spacing), int(height // spacing)
    cells = np.random.choice(cols * rows, n, replace=False)
    x, y = np.divmod(cells, rows)
    return np.vstack((x * spacing - width / 2, y * spacing - height / 2, np.random.rand(n) * 2 * np.pi - np.pi))


class Robotarium:
    """A Robotarium whose robots are the testbed's E-pucks (see the module's docstring)."""

    def __init__(self, number_of_robots=-1, show_figure=True, sim_in_real_time=True,
                 initial_conditions=np.array([])):
        # The Robotarium's own argument checks (AssertionError, as its simulator raises)
        assert isinstance(number_of_robots, int), ("number_of_robots must be an integer, got "
                                                   f"{type(number_of_robots).__name__}")
        assert isinstance(initial_conditions, np.ndarray), ("initial_conditions must be a numpy ndarray, got "
                                                            f"{type(initial_conditions).__name__}")
        assert isinstance(show_figure, bool), f"show_figure must be a bool, got {type(show_figure).__name__}"
        assert isinstance(sim_in_real_time, bool), ("sim_in_real_time must be a bool, got "
                                                    f"{type(sim_in_real_time).__name__}")
        assert 0 <= number_of_robots <= 50, f"number_of_robots must be between 0 and 50, got {number_of_robots}"
        if initial_conditions.size > 0:
            assert initial_conditions.shape == (3, number_of_robots), (
                f"initial_conditions must be 3 x {number_of_robots}, got {initial_conditions.shape}")

        self.number_of_robots = number_of_robots
        self.show_figure = show_figure
        self.sim_in_real_time = sim_in_real_time
        self.initial_conditions = initial_conditions
        self.boundaries = list(g.BOUNDARIES)
        self.time_step = g.TIME_STEP
        self.robot_diameter = g.ROBOT_DIAMETER
        self.robot_radius = g.ROBOT_DIAMETER / 2
        self.wheel_radius = g.WHEEL_RADIUS
        self.base_length = g.BASE_LENGTH
        self.max_linear_velocity = g.MAX_LINEAR_VELOCITY
        self.max_angular_velocity = g.MAX_ANGULAR_VELOCITY
        self.max_wheel_velocity = g.MAX_WHEEL_VELOCITY
        given = initial_conditions.size > 0
        poses = (np.array(initial_conditions, dtype=float) if given
                 else default_initial_conditions(number_of_robots))
        self.poses = poses
        self.velocities = np.zeros((2, number_of_robots))
        self.left_led_commands = []
        self.right_led_commands = []
        self._called_step_already = True
        self._checked_poses_already = False
        self._iterations = 0
        self._checks = g.ChecksCount()
        self._errors = {}
        #: exposure time (s of run time) of the frame the last get_poses() came from
        self.pose_time = math.nan
        setup = RobotariumSetup(number_of_robots, poses.copy(), sim_in_real_time, show_figure, given)
        link = _active_link
        if link is None:
            from testbed.robotarium.standalone import start_standalone

            link = start_standalone(setup)
        else:
            link.announce(setup)
        self._link = link

    def get_poses(self):
        """The poses 3xN [x; y; theta] the localiser saw in the newest processed frame (Robotarium
        coordinates); a robot not seen there is where the loop predicts it (its last pose and the
        commands sent since)."""
        assert not self._checked_poses_already, "Can only call get_poses() once per call of step()."
        self._called_step_already = False
        self._checked_poses_already = True
        poses, t_exposure = self._link.next_poses()
        self.poses = poses
        self.pose_time = float(t_exposure)
        return self.poses

    def set_velocities(self, ids, velocities):
        """Inputs 2xN [v m/s; w rad/s] for the robots ``ids``, each clipped to the Robotarium's
        linear and angular limits as its simulator clips them."""
        velocities = np.array(velocities, dtype=float)
        v, w = velocities[0], velocities[1]
        velocities[0] = np.where(np.abs(v) > self.max_linear_velocity, self.max_linear_velocity * np.sign(v), v)
        velocities[1] = np.where(np.abs(w) > self.max_angular_velocity, self.max_angular_velocity * np.sign(w), w)
        self.velocities[:, ids] = velocities

    def step(self):
        """One control period of the testbed's loop: the inputs go to the robots."""
        assert not self._called_step_already, "Make sure to call get_poses before calling step() again."
        self._called_step_already = True
        self._checked_poses_already = False
        self._checks.add(self.poses, self.velocities)
        self._errors = self._checks.as_dict()
        self._iterations += 1
        self._link.command(self.velocities.copy())

    def call_at_scripts_end(self):
        """Print the Robotarium's end-of-script checks on the poses the script got."""
        print("##### DEBUG OUTPUT #####")
        print(f"Your simulation will take approximately {math.ceil(self._iterations * 0.033)} real seconds when "
              "deployed on the Robotarium. \n")
        for line in self._checks.lines():
            print(f"\t {line}\n" if not line.startswith("No errors") else line)
