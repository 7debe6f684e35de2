"""``testbed run``: the same closed loop on real E-pucks and a real webcam, on the wall clock.

Every robot is stopped on a normal end, on Ctrl-C, on any exception (the loop's ``finally``
and this module's own ``finally`` both send zero speeds), and whenever the newest localisation
is older than ``delays.stale_limit``. ``--dry-run`` opens no robot port: it prints the
detections and the wheel speeds it would send.
"""

from __future__ import annotations

import sys

import numpy as np

from testbed.clock import WallClock
from testbed.loop.build import adjacency_of, formation_of
from testbed.loop.controllers import make_controller
from testbed.loop.feeds import HardwareFeed
from testbed.loop.observations import rows_from_detections
from testbed.loop.report import build_report, write_report
from testbed.loop.runlog import RunLog, read_log
from testbed.loop.runner import ClosedLoop, RunClock
from testbed.loop.scenario import Scenario


class _NoRobots:
    """Dry run: nothing is sent; the loop logs what would have been."""

    collisions = 0

    def send_all(self, steps):
        return np.full(len(steps), np.nan), np.full(len(steps), np.nan)

    def stop_all(self, t):
        pass


def open_camera(source: str, clock, scenario: Scenario, index: int = 0):
    """A live camera, or the replay of a recording (a run folder recorded with --record, a frame
    folder or a video file) on the run's clock (a recording with ``clock`` None is read as fast
    as it decodes). ``index``: the camera's place among several (its size, rate and latency are
    the scenario's ``camera[index]``, or the first camera's where the scenario has fewer)."""
    from testbed.camera.sources import (CameraOpenError, VideoCaptureSource, looks_like_a_file, open_recording,
                                        recording_in)

    cameras = scenario.cameras
    c = cameras[index] if index < len(cameras) else cameras[0]
    if recording_in(source) is not None:
        return open_recording(source, clock=clock)
    if looks_like_a_file(source):
        raise CameraOpenError(f"--camera {source}: no such recording; give the path of a run folder recorded "
                              "with --record, its camera.mkv, or another video file (or a camera index such as 0)")
    return VideoCaptureSource(source, clock, width=c.width, height=c.height, fps=c.fps, latency=c.latency,
                              exposure=c.exposure)


def run_on_robots(scenario: Scenario, args) -> int:
    """The ``testbed run`` command."""
    from testbed.loop.fleet import parse_robot_ports
    from testbed.loop.session import print_summary

    from testbed.live.options import live_view_from_args

    ports = parse_robot_ports(args.robot, scenario.n_robots)
    cameras, calibs = camera_options(args.camera, args.calib)
    with live_view_from_args(args) as live:
        result = run_hardware(scenario, cameras, calibs, ports, args.out, dry_run=args.dry_run,
                              figures=not args.no_figures, video=args.video,
                              progress=not args.no_progress and sys.stderr.isatty(),
                              record=getattr(args, "record", False), overwrite=getattr(args, "overwrite", False),
                              live=live)
    print_summary(result)
    return 1 if result.report.get("failed") else 0


def camera_options(cameras, calibs) -> tuple[list[str], list[str]]:
    """``--camera`` and ``--calib``, given once per camera, paired in order (a single value each
    may also come as a plain string)."""
    from testbed.errors import ConfigurationError

    cameras = [cameras] if isinstance(cameras, str) else list(cameras or [])
    calibs = [calibs] if isinstance(calibs, str) else list(calibs or [])
    if not cameras or len(cameras) != len(calibs):
        raise ConfigurationError(f"{len(cameras)} --camera and {len(calibs)} --calib given: give one --calib after "
                                 "each --camera (--camera /dev/video0 --calib calib/cam1.json --camera /dev/video2 "
                                 "--calib calib/cam2.json)")
    return cameras, calibs


def run_hardware(scenario: Scenario, camera_source, calib, ports: list[str], out=None, *,
                 dry_run: bool = False, figures: bool = True, controller=None, video: bool = False,
                 progress: bool = False, record: bool = False, overwrite: bool = False, live=None):
    """Run the loop on real robots (ports in robot order) and a real camera; -> RunResult.

    ``camera_source`` and ``calib``: one camera and its calibration file, or lists of them, one
    per camera, in the same order (several cameras: :class:`testbed.loop.multicamera.MultiCameraHardwareFeed`;
    with ``record`` each camera's frames go to ``camera-K/`` of the run folder, K = 1, 2, ...).

    ``controller`` overrides the scenario's law (a user controller, see docs/loop.md).
    ``record``: also write the raw frames losslessly (:class:`testbed.camera.sources.RawRecorder`).
    SIGTERM and SIGHUP end the run as Ctrl-C does: every robot stopped, log and report written.
    ``live``: a started :class:`testbed.live.view.LiveView` that watches the run.
    """
    from testbed.loop.shutdown import run_guard

    with run_guard():
        return _run_hardware(scenario, camera_source, calib, ports, out, dry_run=dry_run, figures=figures,
                             controller=controller, video=video, progress=progress, record=record,
                             overwrite=overwrite, live=live)


def _run_hardware(scenario, camera_source, calib, ports, out, *, dry_run, figures, controller, video, progress,
                  record, overwrite, live=None):
    from pathlib import Path

    from testbed.loop.controllers import ControlStep
    from testbed.loop.fleet import FleetRobots
    from testbed.loop.progress import ProgressBar
    from testbed.loop.runfolder import prepare_run_folder
    from testbed.loop.session import FrameRecorder, RunResult, default_run_folder, write_figures
    from testbed.loop.shutdown import shielded
    from testbed.loop.rendered import MissingMarkerRetry, loop_localiser
    from testbed.vision.calibration import load_calibration

    adjacency, formation = adjacency_of(scenario), formation_of(scenario)
    camera_sources, calibs = camera_options(camera_source, calib)
    calibrations = [load_calibration(c) for c in calibs]
    calibration = calibrations[0]  # the first camera's view is the one drawn and shown
    base = WallClock()
    folder = prepare_run_folder(Path(default_run_folder(scenario) if out is None else out), overwrite)
    (folder / "scenario.toml").write_text(f"# Scenario as used on the robots (from {scenario.source}).\n"
                                          + scenario.to_toml())
    robots = _NoRobots()
    fleet = None
    camera = None
    cameras = None  # several cameras: every source, to close
    recorder = None
    raw = None
    loop = None
    log = None
    stopped_report = None
    bar = ProgressBar(scenario.duration, label=scenario.name) if progress and not dry_run else None
    try:
        if not dry_run:
            from testbed.robots.fleet import Fleet

            fleet = Fleet.connect(ports, clock=base)
            robots = FleetRobots(fleet, base, read_back=scenario.link.exchange == "send-and-read")
        clock = RunClock(base)  # the run's time starts once the robots are connected
        if hasattr(robots, "set_time_origin"):
            robots.set_time_origin(clock.t0)
        if len(camera_sources) > 1:
            feed, cameras, raw = _multi_camera_feed(scenario, clock, camera_sources, calibrations, folder, record)
            camera = cameras[0]
        else:
            camera = open_camera(camera_sources[0], clock, scenario)
        log = RunLog(folder, scenario.n_robots)
        if record and raw is None:
            from testbed.camera.sources import RawRecorder

            raw = RawRecorder(folder, camera.width, camera.height, getattr(camera, "fps", None) or scenario.camera.fps)

        def locate(frame):
            if raw is not None:
                raw.write(frame.image, frame.index, frame.t_exposure, frame.t_ready, frame.exposure)
            detections = localiser.locate(frame)
            obs = rows_from_detections(detections, scenario.marker_ids, image=frame.image)
            retry.after(localiser, detections, obs)
            # no ground truth on hardware: the truth table holds the detections (NaN when unseen)
            log.truth.add(np.concatenate(([obs.t_exposure], obs.poses.reshape(-1))))
            return obs

        if len(camera_sources) == 1:
            # the localiser of the emulated loop, with its full-search schedule: a replay of an
            # emulated run's recording then finds what the run found, frame by frame
            localiser = loop_localiser(calibration, scenario.marker_ids)
            retry = MissingMarkerRetry()
            feed = HardwareFeed(clock, camera, locate)
            marker_height = localiser.marker_height
        else:
            marker_height = feed.views.localisers[0].marker_height
        recorder = FrameRecorder(scenario, formation, lambda xy: calibration.plane_to_pixels(np.asarray(xy, dtype=float).reshape(-1, 2),
                                                                         marker_height),
                                 folder / "annotated.mp4" if video else None,
                                 targets=getattr(controller, "formation_targets", True)) if (figures or video) else None

        if live is not None:
            live.setup(scenario, formation, adjacency=adjacency, calibration=calibration,
                       landmarks=[(lm.landmark_id, lm.x, lm.y) for lm in calibration.landmarks],
                       mode="dry run: webcam, no robot moved" if dry_run else "real robots, webcam",
                       image_size=(camera.width, camera.height))

        def show(now, obs, truth):
            if live is not None:
                live.frame(now, obs, truth)
            if recorder is not None:
                recorder(now, obs, truth)
            if bar is not None:
                bar.update(now)
            if dry_run:
                command = loop.last_command
                seen = ", ".join(f"{i + 1}:({p[0]:+.3f},{p[1]:+.3f},{np.degrees(p[2]):+.0f}deg)" if s else f"{i + 1}:-"
                                 for i, (p, s) in enumerate(zip(obs.poses, obs.seen)))
                wheels = "" if command is None else " wheels " + " ".join(f"{l}/{r}" for l, r in command.steps)
                print(f"t={now:6.2f} s  {seen}{wheels}", flush=True)

        step = ControlStep(controller) if controller is not None else make_controller(scenario, adjacency, formation)
        loop = ClosedLoop(scenario, clock, robots, feed, step, log, on_frame=show, dry_run=dry_run,
                          on_commands=live.commands if live is not None else None)
        if live is not None:
            live.attach(loop)
        summary = loop.run()
    finally:
        with shielded():  # a second signal must not cut the stops short
            if fleet is not None:
                try:
                    acknowledged = fleet.stop()  # never raises; the loop's end has stopped them already
                    if loop is not None:
                        loop.summary.stops_acknowledged = len(acknowledged)
                finally:
                    fleet.close()
            if log is not None and not log.closed:
                log.close()
            if bar is not None:
                bar.close()
            if recorder is not None:
                recorder.close()
            if raw is not None:
                raw.close()
            for camera in cameras if cameras is not None else [camera]:
                if camera is None:
                    continue
                closer = getattr(camera, "close", None) or getattr(camera, "release", None)
                if closer is not None:
                    try:
                        closer()
                    except Exception:  # noqa: BLE001 - the report still gets written
                        pass
            if loop is not None and loop.summary.interrupted:
                extra = {"vision_mode": "webcam", "robots_mode": "dry run" if dry_run else "real"}
                stopped_report = build_report(scenario, read_log(folder), formation, adjacency, loop.summary, extra)
                write_report(folder, stopped_report)
            if live is not None and loop is not None and loop.summary.interrupted:
                live.finish(loop.summary.interrupted, stopped_report)
    data = read_log(folder)
    report = build_report(scenario, data, formation, adjacency, summary,
                          {"vision_mode": "webcam", "robots_mode": "dry run" if dry_run else "real",
                           "note": "no ground truth on hardware: formation errors are those of the detections"})
    if figures:
        report["figures"] = write_figures(scenario, folder, data, formation, report,
                                          recorder.snapshots if recorder is not None else [])
    write_report(folder, report)
    if live is not None:
        live.finish(summary.ended, report)
    return RunResult(folder, report, data, summary)


def _multi_camera_feed(scenario, clock, sources: list[str], calibrations: list, folder, record: bool):
    """``(feed, opened sources, CameraRecordings or None)`` of several cameras."""
    from testbed.camera.sources import recording_in
    from testbed.errors import ConfigurationError
    from testbed.loop.multicamera import CameraRecordings, CameraViews, MultiCameraHardwareFeed, view_localiser

    recorded = [recording_in(source) is not None for source in sources]
    if any(recorded) and not all(recorded):
        raise ConfigurationError("--camera: give either live cameras or recordings, not both (recordings are "
                                 "replayed in the order of their own timestamps)")
    opened = []
    try:
        for k, source in enumerate(sources):
            # a replay is paced by the feed, over all recordings at once: its sources must not wait
            opened.append(open_camera(source, None if all(recorded) else clock, scenario, index=k))
        views = CameraViews([view_localiser(c) for c in calibrations], scenario.marker_ids,
                            scenario.delays.stale_limit)
        raw = None
        if record:
            rates = [getattr(camera, "fps", None) or scenario.camera.fps for camera in opened]
            raw = CameraRecordings(folder, calibrations, [(camera.width, camera.height) for camera in opened], rates)
            views.record = raw.write
    except BaseException:
        for camera in opened:
            closer = getattr(camera, "close", None) or getattr(camera, "release", None)
            if closer is not None:
                closer()
        raise
    return MultiCameraHardwareFeed(clock, opened, list(sources), views, scenario.delays.stale_limit), opened, raw
