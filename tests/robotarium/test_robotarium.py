"""Robotarium scripts through ``testbed robotarium``: the Robotarium's own examples (unmodified,
in examples/ with their licence) on emulated E-pucks with full vision, and the parts of the
front end one at a time."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from testbed.cli import main
from testbed.robotarium import geometry as g

EXAMPLES = Path(__file__).parent / "examples"
ROOT = Path(__file__).resolve().parents[2]


def run_cli(script, out: Path, *options: str, args: tuple = ()) -> tuple[int, dict]:
    """``testbed robotarium SCRIPT [ARGS] --out OUT --pace virtual OPTIONS`` -> (exit status, report)."""
    code = main(["robotarium", str(script), *args, "--out", str(out), "--pace", "virtual", *options])
    report = json.loads((out / "report.json").read_text()) if (out / "report.json").exists() else {}
    return code, report


@pytest.mark.parametrize("example, steps", [
    ("consensus/consensus.py", 45),
    ("formation_control/formation_control.py", 60),
    ("leader_follower_static/leader_follower.py", 60),
    ("barrier_certificates/si_barriers_with_boundary.py", 45),
])
def test_robotarium_examples_run_on_emulated_epucks_with_full_vision(tmp_path, example, steps):
    out = tmp_path / "run"
    code, report = run_cli(EXAMPLES / example, out, "--max-steps", str(steps), "--no-figures")
    assert code == 0
    s = report["robotarium"]
    assert report["vision_mode"] == "localiser" and report["robots_mode"] == "emulated"
    assert s["steps"] == steps and s["ended"] == f"step limit ({steps} steps) reached"
    assert report["ending"] == "completed" and not report["failed"]
    # every step was one control period: one processed frame each, the script's commands sent
    commands = np.loadtxt(out / "commands.csv", delimiter=",", skiprows=1)
    assert len(np.unique(commands[:, 0])) == steps
    # inside the Robotarium's boundaries, on the true poses and on what the script saw
    assert s["checks_true"]["boundary"] == 0 and s["checks_seen"]["boundary"] == 0
    assert s["checks_true"]["iterations"] == steps
    # get_poses() carries the camera's latency: never the current truth
    age = s["delays"]["pose_age_s"]
    assert age["count"] >= steps and age["min"] >= report_camera_latency(out) - 0.02
    text = (out / "report.md").read_text()
    assert "get_poses()` returned poses" in text and "latency 115 ms" in text and "scale 0.5" in text
    assert "Radio latency per robot" in text
    assert report["robots_moving_after_stop"] == 0


def report_camera_latency(out: Path) -> float:
    report = json.loads((out / "report.json").read_text())
    return report["robotarium"]["delays"]["camera_latency_s"]


def test_go_to_point_runs_to_its_own_end_with_full_vision(tmp_path):
    out = tmp_path / "run"
    code, report = run_cli(EXAMPLES / "go_to_point/si_go_to_point.py", out, "--no-figures")
    assert code == 0
    s = report["robotarium"]
    assert s["ended"] == "the script ended"  # its while loop found every robot at its goal
    assert 100 < s["steps"] < 1000  # the Robotarium's own simulator takes 302 steps
    assert s["checks_true"]["boundary"] == 0 and s["checks_true"]["collision"] == 0
    assert s["numpy_aliases_restored"] == ["np.mat = np.asmatrix"]  # the 2020 script uses np.mat
    assert "mat" not in np.__dict__  # and only while it ran


SCRIPT = textwrap.dedent("""
    import json, sys
    import numpy as np
    import rps.robotarium as robotarium
    import rps.utilities.misc as misc

    v, w = float(sys.argv[2]), float(sys.argv[3])
    N = 2
    r = robotarium.Robotarium(number_of_robots=N, show_figure=False, sim_in_real_time=False,
                              initial_conditions=np.array([[-0.5, 0.5], [0.0, 0.0], [0.0, 0.0]]))
    x = r.get_poses()
    r.step()
    seen = []
    for k in range(60):
        x = r.get_poses()
        seen.append(x.tolist())
        r.set_velocities(np.arange(N), np.array([[v, v], [w, w]]))
        r.step()
    json.dump({"class": type(r).__module__, "misc": misc.__file__, "seen": seen, "dt": r.time_step,
               "boundaries": r.boundaries, "max_v": r.max_linear_velocity}, open(sys.argv[1], "w"))
    r.call_at_scripts_end()
""")


@pytest.mark.parametrize("robots", ["emulated", "kinematic"])
def test_a_script_gets_the_testbeds_robotarium_and_the_installed_utilities(tmp_path, capsys, robots):
    script = tmp_path / "straight.py"
    script.write_text(SCRIPT)
    out, facts = tmp_path / "run", tmp_path / "facts.json"
    code, report = run_cli(script, out, "--vision", "ideal", "--robots", robots, "--no-figures",
                           args=(str(facts), "0.1", "0"))
    assert code == 0 and report["robots_mode"] == robots
    got = json.loads(facts.read_text())
    assert got["class"] == "testbed.robotarium.api"
    assert "testbed" not in Path(got["misc"]).parts  # rps.utilities: the installed Robotarium package
    assert got["boundaries"] == [-1.6, -1.0, 3.2, 2.0] and got["max_v"] == 0.2 and got["dt"] == 0.033
    assert "No errors in your simulation!" in capsys.readouterr().out
    # geometry: 0.1 m/s in the Robotarium is 0.05 m/s on the testbed at scale 0.5, straight along x
    truth = np.loadtxt(out / "truth.csv", delimiter=",", skiprows=1)
    seen = np.array(got["seen"])  # (steps, 3, N), Robotarium coordinates
    assert np.allclose(seen[0, 0], [-0.5, 0.5], atol=0.01)
    speed = np.diff(truth[-10:, 1]) / np.diff(truth[-10:, 0])
    assert np.allclose(speed, 0.05, atol=0.004)
    assert np.allclose(seen[-1, 1], 0.0, atol=0.01)
    # the delay: the script's last poses lag the true ones by about the pose age
    moved_seen = seen[-1, 0, 0] - seen[0, 0, 0]
    end_true = truth[-1, 1] / 0.5 - (-0.5)
    lag = (end_true - moved_seen) / 0.1
    assert 0.1 < lag < 0.5


def test_wheel_saturation_and_the_robotarium_actuator_check_are_reported(tmp_path):
    script = tmp_path / "spin.py"
    script.write_text(SCRIPT)
    out, facts = tmp_path / "run", tmp_path / "facts.json"
    # full speed and full turn: the Robotarium's wheels exceed their limit, and so do the E-puck's
    code, report = run_cli(script, out, "--vision", "ideal", "--no-figures", args=(str(facts), "0.2", "3.6"))
    assert code == 0
    s = report["robotarium"]
    assert s["steps"] == 61 and s["checks_seen"]["actuator"] == 60  # all but the first step(), at rest
    assert s["saturated_fraction"] > 0.8
    assert "Simulation had 60 iteration(s) where the actuator limits were exceeded." in s["checks_seen_lines"]
    commands = np.loadtxt(out / "commands.csv", delimiter=",", skiprows=1)
    assert np.abs(commands[:, 9:11]).max() == 1000  # wheels at the firmware's limit


def test_the_checks_count_as_the_robotariums_simulator_counts_them():
    from rps.robotarium import Robotarium as Simulator

    rng = np.random.default_rng(3)
    sim = Simulator(number_of_robots=6, show_figure=False, sim_in_real_time=False,
                    initial_conditions=np.zeros((3, 6)))
    ours = g.ChecksCount()
    for _ in range(50):
        poses = np.vstack((rng.uniform(-1.9, 1.9, 6), rng.uniform(-1.2, 1.2, 6), rng.uniform(-3, 3, 6)))
        dxu = np.vstack((rng.uniform(-0.2, 0.2, 6), rng.uniform(-3, 3, 6)))
        sim.poses, sim.velocities = poses, dxu
        errors = sim._validate()
        ours.add(poses, dxu)
    assert ours.boundary == errors["boundary"] and ours.collision == errors["collision"]
    assert ours.actuator == errors["actuator"]


def test_arena_map_scales_positions_and_speeds_and_keeps_angles():
    m = g.ArenaMap(1.6, 1.0)
    assert m.scale == 0.5
    poses = np.array([[1.6, -1.6], [1.0, -1.0], [np.pi, 0.5]])
    t = m.poses_to_testbed(poses)
    assert np.allclose(t, [[0.8, 0.5, np.pi], [-0.8, -0.5, 0.5]])
    assert np.allclose(m.poses_to_robotarium(t), poses)
    assert np.allclose(m.inputs_to_testbed(np.array([[0.2], [3.0]])), [[0.1, 3.0]])
    assert g.ArenaMap(2.0, 1.0).scale == 0.5 and g.ArenaMap(3.2, 3.0).scale == 1.0


def test_a_script_that_raises_stops_every_robot_and_names_the_error(tmp_path, capsys):
    script = tmp_path / "broken.py"
    script.write_text(textwrap.dedent("""
        import numpy as np
        import rps.robotarium as robotarium
        r = robotarium.Robotarium(number_of_robots=3, show_figure=False, sim_in_real_time=False)
        for k in range(40):
            x = r.get_poses()
            r.set_velocities(np.arange(3), np.array([[0.1] * 3, [0.5] * 3]))
            r.step()
        raise ZeroDivisionError("the script's own bug")
    """))
    out = tmp_path / "run"
    code, report = run_cli(script, out, "--vision", "ideal", "--no-figures")
    assert code == 1  # a run that failed, not bad input
    err = capsys.readouterr().err
    assert "ZeroDivisionError: the script's own bug (broken.py line 9)" in err
    assert report["robots_moving_after_stop"] == 0 and report["ending"].startswith("stopped by an error")
    events = (out / "events.csv").read_text()
    assert "all_stopped" in events


def test_bad_input_is_one_line(tmp_path, capsys):
    assert main(["robotarium", str(tmp_path / "missing.py")]) == 2
    assert capsys.readouterr().err.strip().count("\n") == 0
    edge = tmp_path / "edge.py"
    edge.write_text(SCRIPT.replace("[[-0.5, 0.5], [0.0, 0.0], [0.0, 0.0]]", "[[-0.5, 0.5], [0.0, 0.98], [0.0, 0.0]]"))
    assert main(["robotarium", str(edge), str(tmp_path / "f.json"), "0", "0", "--out", str(tmp_path / "e")]) == 2
    assert "put robot 2 at (0.5, 0.98)" in capsys.readouterr().err
    empty = tmp_path / "empty.py"
    empty.write_text("print('no robotarium here')\n")
    assert main(["robotarium", str(empty), "--out", str(tmp_path / "run")]) == 2
    assert "ended without creating a Robotarium" in capsys.readouterr().err


def test_the_class_imported_directly_runs_a_plain_python_script(tmp_path):
    script = tmp_path / "direct.py"
    script.write_text(textwrap.dedent("""
        import numpy as np
        from testbed.robotarium import Robotarium
        r = Robotarium(number_of_robots=2, show_figure=False, sim_in_real_time=False,
                       initial_conditions=np.array([[0.0, 0.5], [0.0, 0.0], [0.0, 0.0]]))
        for k in range(25):
            x = r.get_poses()
            r.set_velocities(np.arange(2), np.array([[0.05, 0.05], [0.0, 0.0]]))
            r.step()
        r.call_at_scripts_end()
    """))
    out = tmp_path / "run"
    env = dict(os.environ, PYTHONPATH=str(ROOT), TESTBED_ROBOTARIUM_OUT=str(out),
               TESTBED_ROBOTARIUM_VISION="ideal", TESTBED_ROBOTARIUM_PACE="virtual")
    done = subprocess.run([sys.executable, str(script)], env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["robotarium"]["steps"] == 25 and report["robotarium"]["ended"] == "the script ended"
    assert report["robots_moving_after_stop"] == 0


@pytest.mark.parametrize("signal_name, status", [("SIGTERM", 143), ("SIGINT", 130)])
def test_a_signal_during_the_run_stops_every_robot_and_the_report_has_the_robotarium_part(tmp_path, signal_name,
                                                                                          status):
    script = tmp_path / "signalled.py"
    script.write_text(textwrap.dedent(f"""
        import os, signal
        import numpy as np
        import rps.robotarium as robotarium
        r = robotarium.Robotarium(number_of_robots=3, show_figure=False, sim_in_real_time=False)
        for k in range(200):
            x = r.get_poses()
            r.set_velocities(np.arange(3), np.array([[0.1] * 3, [0.5] * 3]))
            r.step()
            if k == 20:
                os.kill(os.getpid(), signal.{signal_name})  # as from a terminal or a process manager
    """))
    out = tmp_path / "run"
    code, report = run_cli(script, out, "--vision", "ideal", "--no-figures")
    assert code == status
    assert report["robots_moving_after_stop"] == 0 and "all_stopped" in (out / "events.csv").read_text()
    assert 20 <= report["robotarium"]["steps"] <= 23
    assert "get_poses()` returned poses" in (out / "report.md").read_text()


def test_real_robot_path_drives_ports_and_stops_every_robot(tmp_path, recorded_arena, pty_robots):
    """``--camera --calib --robot``: the script drives robots behind pseudo-terminals (the OS serial
    path, as /dev/rfcommN) seen in a recorded video, on the wall clock; every robot ends stopped."""
    from testbed.robotarium.link import RobotariumSetup
    from testbed.robotarium.session import scenario_for

    initial = np.array([[-0.5, 0.5], [0.0, 0.0], [0.0, 0.0]])
    s = scenario_for(RobotariumSetup(2, initial, False, False, True), g.ArenaMap(1.6, 1.0), "robotarium-x",
                     duration=10.0, seed=1)
    poses = g.ArenaMap(1.6, 1.0).poses_to_testbed(initial)
    video, calib = recorded_arena(s, poses, 60)
    ports, emulator = pty_robots(2, poses)
    script, facts, out = tmp_path / "straight.py", tmp_path / "facts.json", tmp_path / "run"
    script.write_text(SCRIPT.replace("range(60)", "range(25)"))
    code = main(["robotarium", str(script), str(facts), "0.1", "0", "--out", str(out), "--camera", str(video),
                 "--calib", str(calib), "--robot", f"1={ports[0]}", "--robot", f"2={ports[1]}", "--no-figures"])
    assert code == 0
    report = json.loads((out / "report.json").read_text())
    s = report["robotarium"]
    assert report["robots_mode"] == "real" and s["clock"] == "wall" and s["steps"] == 26
    assert s["initial_conditions"] == "where the robots stood" and s["checks_true"] is None
    seen = np.array(json.loads(facts.read_text())["seen"])
    assert np.allclose(seen[:, :2, 0], [-0.5, 0.0], atol=0.01)  # the video's robots stand still
    commands = np.loadtxt(out / "commands.csv", delimiter=",", skiprows=1)
    assert np.all(commands[2:, 9:11] > 0)  # both wheels forward: 0.05 m/s straight ahead
    assert np.all(emulator.world.wheel_rates(emulator.clock.now() + 0.5) == 0)


def test_sim_in_real_time_runs_the_loop_on_the_wall_clock(tmp_path):
    script = tmp_path / "realtime.py"
    script.write_text(SCRIPT.replace("sim_in_real_time=False", "sim_in_real_time=True").replace("range(60)",
                                                                                                "range(12)"))
    out = tmp_path / "run"
    # --pace script (the default) follows the script's sim_in_real_time
    code = main(["robotarium", str(script), str(tmp_path / "facts.json"), "0.1", "0", "--out", str(out),
                 "--vision", "ideal", "--no-figures"])
    assert code == 0
    report = json.loads((out / "report.json").read_text())
    assert report["robotarium"]["clock"] == "wall" and report["robotarium"]["sim_in_real_time"] is True
    assert report["wall_time_s"] >= 0.9 * report["sim_time_s"]  # paced: never ahead of the wall clock
