"""A whole emulated run: scenario in, run folder out.

:func:`emulate` builds the parts a scenario describes (robots, camera and localiser or their
stand-ins, the controller), runs the closed loop on a virtual clock, and leaves a run folder:

    scenario.toml     the scenario exactly as used (after ``extends`` and overrides)
    truth.csv, detections.csv, commands.csv, events.csv   streamed while running
    log.npz           the same tables, compact, written when the run ends (also on errors)
    report.md, report.json
    figures/          snapshots.png, trajectories.png, states.png, error.png, delays.png
    annotated.mp4     annotated camera view (with ``video=True``): detections drawn on the frames
    camera.mkv (+ .timestamps.csv), calib.json   raw frames, lossless (with ``record=True``)
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from testbed.clock import VirtualClock
from testbed.loop import figures as fig
from testbed.loop.build import adjacency_of, formation_of, initial_poses
from testbed.loop.controllers import make_controller
from testbed.loop.feeds import EmulatedFeed
from testbed.loop.figure_process import FigureProcess
from testbed.loop.progress import ProgressBar
from testbed.loop.report import build_report, write_report
from testbed.loop.runlog import LogData, RunLog, read_log
from testbed.loop.runner import ClosedLoop, LoopSummary, RunClock
from testbed.loop.runfolder import default_run_folder as _default_run_folder, prepare_run_folder
from testbed.loop.scenario import Scenario
from testbed.loop.shutdown import run_guard, shielded
from testbed.loop.standins import CameraTiming, IdealVision, KinematicRobots

VISION_MODES = ("auto", "localiser", "ideal")
ROBOT_MODES = ("auto", "emulated", "kinematic", "pty")
#: Shown until the first frame is through: loading the compiled kernels (a first run on a
#: machine has compiled them before, saying so: testbed/warmup.py).
FIRST_FRAME_NOTE = "starting (loading the compiled kernels)"


@dataclass
class RunResult:
    """What :func:`emulate` returns: the folder (None if kept in memory), the report dict, the log."""

    folder: Path | None
    report: dict
    log: LogData
    summary: LoopSummary


def default_run_folder(scenario: Scenario, root: str | Path = "runs") -> Path:
    """``runs/<scenario name made safe for a path>-<date>-<time>``."""
    return _default_run_folder(scenario.name, root)


class FrameRecorder:
    """Annotated pictures at the scenario's snapshot times, and optionally every frame to a video."""

    def __init__(self, scenario: Scenario, formation, to_pixels=None, video_path: Path | None = None,
                 targets: bool = True) -> None:
        self.s = scenario
        self.formation = formation
        self.targets = targets  # False: the controller has no formation (a Robotarium script), draw none
        self.view = fig.TopView(scenario.arena.width, scenario.arena.height)
        self.to_pixels = to_pixels
        self.times = sorted(t for t in scenario.report.snapshot_times if t <= scenario.duration + 1e-9)
        self.snapshots: list[tuple[float, np.ndarray]] = []
        self.video_path = video_path
        self._writer = None

    def __call__(self, now: float, obs, true_poses) -> None:
        want_snapshot = len(self.snapshots) < len(self.times) and obs.t_exposure >= self.times[len(self.snapshots)] - 1e-9
        self._last = obs  # the final state is drawn from it if the last snapshot time is never reached
        if not want_snapshot and self.video_path is None:
            return
        image = self._picture(obs)
        if want_snapshot:
            self.snapshots.append((self.times[len(self.snapshots)], image))
        if self.video_path is not None:
            self._write(image)

    def _picture(self, obs) -> np.ndarray:
        from testbed.loop.drive import control_points

        seen = obs.seen
        targets = None
        if np.any(seen) and self.targets:
            r = self.s.controller.control_point
            cp = control_points(np.nan_to_num(obs.poses), r)
            f = self.formation.positions(obs.t_exposure)
            centre = np.mean(cp[seen] - f[seen], axis=0)
            # targets are drawn for the axle centres the formation implies
            heading = np.nan_to_num(obs.poses[:, 2])
            targets = f + centre - r * np.column_stack((np.cos(heading), np.sin(heading)))
        image = obs.image if self.to_pixels is not None else None
        return fig.annotate(image, self.to_pixels, self.view, obs.t_exposure, obs.poses, seen, targets)

    def _write(self, image: np.ndarray) -> None:
        import cv2

        if self._writer is None:
            h, w = image.shape[:2]
            self._writer = cv2.VideoWriter(str(self.video_path), cv2.VideoWriter_fourcc(*"mp4v"),
                                           self.s.camera.fps, (w, h))
        self._writer.write(image)

    def close(self) -> None:
        last = getattr(self, "_last", None)
        if last is not None and len(self.snapshots) < len(self.times):
            # the last snapshot time is the run's end, after its last frame: show that frame
            self.snapshots.append((float(last.t_exposure), self._picture(last)))
        self._last = None
        if self._writer is not None:
            self._writer.release()
            self._writer = None


def check_marker_ids(scenario: Scenario) -> None:
    """Refuse, in one line, a scenario whose robots need marker IDs the marker family lacks
    (a rendered run would otherwise lose those robots without saying why)."""
    from testbed.errors import ConfigurationError
    from testbed.vision import markers

    known = {int(i) for i in markers.ROBOT_IDS}
    missing = [i for i in scenario.marker_ids if i not in known]
    if missing:
        shown = ", ".join(map(str, missing[:5])) + (f" and {len(missing) - 5} more" if len(missing) > 5 else "")
        raise ConfigurationError(
            f"scenario {scenario.name!r} has {scenario.n_robots} robots and needs marker IDs the marker family "
            f"does not have ({shown}; the family has {len(known)} robot IDs, {min(known)}..{max(known)}): run it "
            "with --vision ideal, or give robots.marker_ids from the family")


def make_vision(scenario: Scenario, mode: str, rng: np.random.Generator):
    """The vision stage: ``(vision, to_pixels or None, mode used)``."""
    if mode not in VISION_MODES:
        from testbed.errors import ConfigurationError

        raise ConfigurationError(f"vision mode {mode!r} is not allowed: one of {', '.join(VISION_MODES)}")
    if mode == "auto":
        mode = scenario.vision.mode
    if mode == "ideal":
        return IdealVision(scenario, rng), None, "ideal"
    from testbed.loop.rendered import RenderedVision, vision_available

    if not vision_available():
        from testbed.errors import TestbedError

        raise TestbedError("the synthetic camera or the localiser is not installed; run with --vision ideal")
    check_marker_ids(scenario)
    if scenario.extra_cameras:
        from testbed.loop.multicamera import MultiCameraVision, MultiRateVision, cameras_expose_together

        vision = (MultiCameraVision if cameras_expose_together(scenario) else MultiRateVision)(scenario, rng)
    else:
        vision = RenderedVision(scenario, rng)
    return vision, vision.to_pixels, "localiser"


def make_robots(scenario: Scenario, mode: str, clock, initial: np.ndarray, rng: np.random.Generator):
    """The robots: ``(robots, mode used)``; 'emulated' drives emulated firmware through protocol bytes
    in this process, 'pty' in another process behind pseudo-terminals (wall clock only)."""
    if mode not in ROBOT_MODES:
        from testbed.errors import ConfigurationError

        raise ConfigurationError(f"robots mode {mode!r} is not allowed: one of {', '.join(ROBOT_MODES)}")
    if mode == "pty":
        from testbed.loop.ptyrobots import PtyRobots

        return PtyRobots(scenario, clock, initial, rng), "pty"
    if mode in ("auto", "emulated"):
        try:
            from testbed.loop.fleet import EmulatedRobots, fleet_available
        except ImportError:
            fleet_available = None
        if fleet_available is not None and fleet_available():
            return EmulatedRobots(scenario, clock, initial, rng), "emulated"
        if mode == "emulated":
            from testbed.errors import TestbedError

            raise TestbedError("the emulated robots (testbed.robots) are not installed; run with --robots kinematic")
    return KinematicRobots(scenario, clock, initial, rng), "kinematic"


def emulate(scenario: Scenario, folder: str | Path | None = None, *, vision: str = "auto", robots: str = "auto",
            figures: bool = True, video: bool = False, progress: bool = False, controller=None,
            clock=None, render_thread: bool = True, record: bool = False, overwrite: bool = False,
            live=None) -> RunResult:
    """Run one scenario on a virtual clock. ``folder`` None keeps everything in memory (no figures).

    ``controller`` overrides the scenario's law with a user controller object or function
    (see :mod:`testbed.loop.controllers`). Deterministic for the scenario's seed on the default
    virtual clock; ``clock=WallClock()`` runs the same emulation in real time.
    ``render_thread``: render each frame on a worker thread while the loop's thread localises
    and controls the frames before it (same results, less wall time on two or more cores).
    ``record``: also write the raw frames losslessly with their timestamps
    (:class:`testbed.camera.sources.RawRecorder`) and the camera's calibration (``calib.json``),
    so ``testbed run --camera FOLDER --calib FOLDER/calib.json`` replays the run's images.
    ``folder`` must be new or empty unless ``overwrite`` (which empties a previous run's folder).
    ``live``: a started :class:`testbed.live.view.LiveView` that watches the run (the log is the
    same with and without it).

    SIGTERM and SIGHUP end the run as Ctrl-C does (:mod:`testbed.loop.shutdown`): every robot is
    stopped, the log completed and a report written that says how the run ended; then the
    exception (:class:`~testbed.loop.shutdown.RunTerminated`) goes on to the caller.
    """
    with run_guard():
        return _emulate(scenario, folder, vision=vision, robots=robots, figures=figures, video=video,
                        progress=progress, controller=controller, clock=clock, render_thread=render_thread,
                        record=record, overwrite=overwrite, live=live)


def _emulate(scenario, folder, *, vision, robots, figures, video, progress, controller, clock, render_thread,
             record, overwrite, live=None) -> RunResult:
    from testbed.loop.controllers import ControlStep

    folder = prepare_run_folder(folder, overwrite) if folder is not None else None
    # forked before any part of the run exists (no threads yet): imports matplotlib while the loop runs
    painter = FigureProcess() if folder is not None and figures else None
    clock = clock if clock is not None else VirtualClock()
    adjacency = adjacency_of(scenario)
    start = initial_poses(scenario)
    formation = formation_of(scenario, start)
    robot_side = log = loop = recorder = raw = bar = stopped_report = None
    extra = {}
    try:
        robot_side, robots_used = make_robots(scenario, robots, clock, start, np.random.default_rng([scenario.seed, 1]))
        vision_stage, to_pixels, vision_used = make_vision(scenario, vision, np.random.default_rng([scenario.seed, 2]))
        extra = {"vision_mode": vision_used, "robots_mode": robots_used}
        timing = getattr(vision_stage, "timing", None) or CameraTiming.for_scenario(scenario, scenario.seed)
        step = ControlStep(controller) if controller is not None else make_controller(scenario, adjacency, formation)
        if folder is not None:
            (folder / "scenario.toml").write_text(
                f"# Scenario as used for this run (from {scenario.source or scenario.name}).\n" + scenario.to_toml())
        log = RunLog(folder, scenario.n_robots)
        if folder is not None and (figures or video):
            recorder = FrameRecorder(scenario, formation, to_pixels, folder / "annotated.mp4" if video else None,
                                     targets=getattr(controller, "formation_targets", True))
        raw = _raw_recorder(scenario, folder, vision_stage) if record and folder is not None else None
        on_frame = recorder if raw is None or hasattr(raw, "cameras") else _tapped(recorder, raw,
                                                                                  scenario.camera.exposure)
        bar = ProgressBar(scenario.duration, label=scenario.name, starting=FIRST_FRAME_NOTE) if progress else None
        if live is not None:
            live.setup(scenario, formation, adjacency=adjacency, calibration=getattr(vision_stage, "calibration", None),
                       landmarks=_scene_landmarks(vision_stage),
                       mode=f"emulation: {vision_used} vision, {robots_used} robots, "
                            f"{'wall' if getattr(clock, 'realtime', False) else 'virtual'} clock")
            on_frame = _both(on_frame, live.frame)
        clock = RunClock(clock)  # the run starts now that the robots are connected and the parts built
        if hasattr(robot_side, "set_time_origin"):
            robot_side.set_time_origin(clock.t0)
        if hasattr(vision_stage, "views"):  # cameras with their own timing
            from testbed.loop.multicamera import MultiRateFeed

            feed = MultiRateFeed(scenario, clock, robot_side, vision_stage, render_thread=render_thread)
        else:
            feed = EmulatedFeed(scenario, clock, robot_side, vision_stage, timing, render_thread=render_thread)
        loop = ClosedLoop(scenario, clock, robot_side, feed, step, log, on_frame=on_frame,
                          progress=bar.update if bar else None, on_commands=live.commands if live else None)
        if live is not None:
            live.attach(loop)
        summary = loop.run()
    except BaseException:
        if painter is not None:
            painter.close()
        raise
    finally:
        with shielded():  # a second Ctrl-C or SIGTERM must not leave a robot or a file half done
            _close_parts(robot_side, loop, log, bar, recorder, raw, clock)
            if folder is not None and loop is not None and loop.summary.interrupted:
                # the log is complete up to the interruption; a report says what happened
                stopped_report = _finish_folder(scenario, folder, read_log(folder), formation, adjacency,
                                                loop.summary, recorder, extra, figures=False)
            if live is not None and loop is not None and loop.summary.interrupted:
                live.finish(loop.summary.interrupted, stopped_report)
    try:
        # the tables as logged (log.npz holds the same arrays; reading it back would only decompress them)
        data = LogData(log.arrays(), {t.name: t.columns for t in log.tables})
        report = _finish_folder(scenario, folder, data, formation, adjacency, summary, recorder, extra,
                                figures=figures, painter=painter)
    finally:
        if painter is not None:
            painter.close()
    if live is not None:
        live.finish(summary.ended, report)
    return RunResult(folder=folder, report=report, log=data, summary=summary)


def _both(first, second):
    """``on_frame`` calling ``first`` (if any), then ``second``."""
    if first is None:
        return second

    def on_frame(now, obs, true_poses):
        first(now, obs, true_poses)
        second(now, obs, true_poses)

    return on_frame


def _scene_landmarks(vision_stage) -> list[tuple[int, float, float]]:
    """``[(id, x, y)]`` of the synthetic scene's floor landmarks (none with ideal vision)."""
    scene = getattr(getattr(vision_stage, "camera", None), "scene", None)
    return [(lm.landmark_id, lm.x, lm.y) for lm in getattr(scene, "landmarks", ())]


def _raw_recorder(scenario: Scenario, folder: Path, vision_stage):
    """The raw recording of an emulated run, and the calibration to replay it with."""
    from testbed.errors import ConfigurationError

    calibration = getattr(vision_stage, "calibration", None)
    if hasattr(vision_stage, "views"):  # cameras with their own timing: one recording per camera
        from testbed.loop.multicamera import CameraRecordings

        return CameraRecordings.of_vision(folder, vision_stage)
    if len(getattr(vision_stage, "cameras", ())) > 1:
        raise ConfigurationError("--record cannot record cameras that expose together (one fps, exposure and "
                                 "phase: their frames are merged per slot, which a replay cannot repeat): give "
                                 "each [[camera]] table after the first a phase (e.g. phase = 0.001), or run "
                                 "without --record")
    if calibration is None:
        raise ConfigurationError("--record needs rendered frames: run with --vision localiser (ideal vision has "
                                 "no images)")
    from testbed.camera.sources import RawRecorder
    from testbed.vision.calibration import save_calibration

    save_calibration(calibration, str(folder / "calib.json"))
    return RawRecorder(folder, scenario.camera.width, scenario.camera.height, scenario.camera.fps)


def _tapped(recorder, raw, exposure: float):
    """``on_frame`` that records each processed frame raw, then calls ``recorder`` (or nothing)."""

    def on_frame(now, obs, true_poses):
        if obs.image is not None:
            raw.write(obs.image, obs.frame_index, obs.t_exposure, obs.t_ready, exposure)
        if recorder is not None:
            recorder(now, obs, true_poses)

    return on_frame
def _close_parts(robot_side, loop, log, bar, recorder, raw, clock) -> None:
    """Close whatever of a run was built, each part whatever the others do."""
    if robot_side is not None and loop is None and hasattr(robot_side, "stop_all"):
        try:
            robot_side.stop_all(0.0)  # built, but the loop (whose end stops them) never ran
        except Exception as error:  # noqa: BLE001
            print(f"warning: stopping the robots failed: {error}", file=sys.stderr)
    if robot_side is not None:
        try:
            moving = getattr(robot_side, "moving", None)
            if loop is not None and moving is not None and getattr(robot_side, "name", "") != "pty":
                loop.summary.robots_moving_after_stop = moving()
            if loop is not None:
                loop.summary.stops_acknowledged = getattr(robot_side, "stops_acknowledged", -1)
        finally:
            closer = getattr(robot_side, "close", None)
            if closer is not None:
                try:
                    closer()
                except Exception as error:  # noqa: BLE001 - the log and report still get written
                    print(f"warning: closing the robots failed: {error}", file=sys.stderr)
            if loop is not None and getattr(robot_side, "name", "") == "pty" and moving is not None:
                loop.summary.robots_moving_after_stop = moving()
    if log is not None and not log.closed:
        log.close()
    if bar is not None:
        bar.close(clock.now())
    if recorder is not None:
        recorder.close()
    if raw is not None:
        raw.close()


def _finish_folder(scenario, folder, data, formation, adjacency, summary, recorder, extra, figures: bool,
                   painter=None) -> dict:
    report = build_report(scenario, data, formation, adjacency, summary, extra)
    if folder is None:
        return report
    if figures:
        snapshots = recorder.snapshots if recorder else []
        drawn = painter.draw(scenario, folder, data, formation, report, snapshots) if painter is not None else None
        report["figures"] = drawn if drawn is not None else write_figures(scenario, folder, data, formation, report,
                                                                          snapshots)
    write_report(folder, report)
    return report


def write_figures(scenario: Scenario, folder: Path, data: LogData, formation, report: dict,
                  snapshots: list) -> dict:
    """The paper-style figures of a run (:func:`testbed.loop.figures.write_run_figures`); returns
    {name: path relative to the folder}."""
    return fig.write_run_figures(scenario, folder, data, formation, report, snapshots)


def print_summary(result: RunResult, stream=None) -> None:
    """A few lines a user reads after a run."""
    stream = stream or sys.stdout
    r = result.report
    settle = r["settling_time_s"]
    lines = [f"scenario {r['scenario']}: {r['description']}"]
    lines.append(f"  robots: {r['robots_mode']}; vision: {r['vision_mode']}")
    if r.get("failed"):
        lines.append("  RUN FAILED: " + "; ".join(r["failures"]))
    if r.get("faults"):
        lines.append("  faults: " + "; ".join(r["faults"]))
    if r.get("failed"):
        pass  # a formation verdict would mean nothing
    elif r["reached"]:
        lines.append(f"  formation reached at {settle:.2f} s (every pairwise error within "
                     f"{r['tolerance_m'] * 100:g} cm)" + (f"; bound {r['bound']:.2f} s" if "bound" in r else ""))
    else:
        lines.append("  formation NOT reached within the run" + (f" (bound {r['bound']:.2f} s)" if "bound" in r else ""))
    rms = r["rms_deviation_after_mm"]
    lines.append(f"  final worst pairwise error {r['final_worst_pair_error_mm']:.1f} mm"
                 + (f"; RMS after {r['tracking_after_s']:g} s: {rms:.1f} mm" if np.isfinite(rms) else ""))
    d = r["loop_delay_s"]
    if d.get("count"):
        lines.append(f"  loop delay {d['min']:.3f}-{d['max']:.3f} s (mean {d['mean']:.3f} s, of which "
                     f"{r['added_delay_s']:g} s added on purpose); saturated {100 * r['saturated_fraction']:.0f} % of commands")
    lines.append(f"  {r['sim_time_s']:.1f} s emulated in {r['wall_time_s']:.1f} s; frames dropped {r['frames_dropped']}, "
                 f"markers lost {r['markers_lost']}, collisions {r['collisions']}")
    if result.folder is not None:
        lines.append(f"  run folder: {result.folder}  (report.md, figures/)")
    stream.write("\n".join(lines) + "\n")
