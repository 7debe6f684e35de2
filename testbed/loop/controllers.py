"""Bring your own controller: the Python API the loop calls every control step.

A controller is either

* an object with ``compute(t, positions)`` -> u and ``record_applied(u_applied)``, the interface
  of the paper's :class:`testbed.control.controller.FormationController`: ``positions`` (N, 2)
  are the robots' control points (r ahead of the axle, Sec. V-B) and ``u`` (N, 2) their desired
  velocities in m/s; ``record_applied`` receives what the robots will really execute after
  saturation and rounding (the paper's predictor integrates this; a user controller may ignore
  it); or
* a plain function (or any callable) ``f(t, poses)`` -> u, with ``poses`` (N, 3) the control
  points and headings [x, y, heading]; give it a ``record_applied`` attribute to see applied inputs.

``t`` is the exposure time of the frame the positions come from (s). Scenarios name a user
controller as ``controller.law = "package.module:name"`` or ``"path/to/file.py:name"``; if
``name`` is a class, or a function whose first parameter is called ``context``, it is called as
``name(context, **controller.options)`` with a :class:`ControllerContext` to build the
controller; otherwise it is the controller itself. See ``docs/loop.md``.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from testbed.loop.scenario import Scenario, ScenarioError


@dataclass(frozen=True)
class ControllerContext:
    """What a user controller may need to set itself up."""

    n_robots: int
    adjacency: np.ndarray    # (N, N), a_ij = 1 when robot i receives from j
    formation: Any           # .positions(t) (N, 2), .velocities(t) (N, 2)
    h: float                 # nominal input delay (s)
    dt: float                # control period (s): one camera frame
    control_point: float     # r (m)
    max_speed: float         # m/s
    scenario: Scenario


class EndRun(Exception):
    """Raised by a controller's step to end the run now, as a normal end (every robot stopped,
    the run reported as completed); ``str()`` says why, for the report."""


class ControlStep:
    """The loop's single calling convention over both kinds of controller.

    ``step(t, poses)`` with poses (N, 3) control points and headings -> u (N, 2);
    ``applied(u_applied)`` forwards what the robots will execute.
    """

    def __init__(self, controller: Any) -> None:
        self.controller = controller
        if hasattr(controller, "compute"):
            compute = controller.compute
            self._step = lambda t, poses: compute(t, poses[:, :2])
        elif callable(controller):
            self._step = controller
        else:
            raise ScenarioError("", "controller.law", f"{controller!r} is neither an object with compute(t, positions) "
                                "nor a function f(t, poses)")
        #: u is [v, w] of the axle instead of the control point's velocity (see the module's docstring)
        self.unicycle = bool(getattr(controller, "outputs_unicycle", False))
        self._record = getattr(controller, "record_applied", None)
        self._record_takes_duration = self._record is not None and _takes_duration(self._record)
        if hasattr(controller, "compute"):
            self.step = self._step_checked  # the paper's controllers skip the lambda

    def step(self, t: float, poses: np.ndarray) -> np.ndarray:
        """Desired control-point velocities (N, 2) for poses (N, 3) at time t."""
        u = np.asarray(self._step(t, poses), dtype=float)
        if u.shape != (len(poses), 2):
            raise ValueError(f"the controller returned an array of shape {u.shape}; it must return "
                             f"desired control-point velocities of shape ({len(poses)}, 2) in m/s")
        return u

    def _step_checked(self, t: float, poses: np.ndarray) -> np.ndarray:
        u = self.controller.compute(t, poses[:, :2])
        if type(u) is not np.ndarray or u.dtype != np.float64:
            u = np.asarray(u, dtype=float)
        if u.shape != (len(poses), 2):
            raise ValueError(f"the controller returned an array of shape {u.shape}; it must return "
                             f"desired control-point velocities of shape ({len(poses)}, 2) in m/s")
        return u

    def applied(self, u_applied: np.ndarray, duration: float | None = None, period: float | None = None) -> None:
        """Forward ``u_applied`` (N, 2), held for ``duration`` s (default: one control period).

        A ``record_applied`` without a ``duration`` parameter gets the input once per control
        ``period`` of the duration instead.
        """
        if self._record is None:
            return
        if duration is None:
            self._record(u_applied)
        elif self._record_takes_duration:
            self._record(u_applied, duration=duration)
        else:
            for _ in range(max(1, int(round(duration / (period or duration))))):
                self._record(u_applied)


def _takes_duration(record: Callable) -> bool:
    try:
        return "duration" in inspect.signature(record).parameters
    except (TypeError, ValueError):
        return False


def context_for(scenario: Scenario, adjacency: np.ndarray, formation: Any) -> ControllerContext:
    return ControllerContext(
        n_robots=scenario.n_robots, adjacency=adjacency, formation=formation, h=scenario.controller.h,
        dt=1.0 / scenario.camera.fps, control_point=scenario.controller.control_point,
        max_speed=scenario.limits.max_speed, scenario=scenario)


def make_controller(scenario: Scenario, adjacency: np.ndarray, formation: Any) -> ControlStep:
    """The controller the scenario names, wrapped in a :class:`ControlStep`."""
    c = scenario.controller
    context = context_for(scenario, adjacency, formation)
    if c.law in ("fixed-time", "baseline"):
        return ControlStep(paper_controller(context, baseline=c.law == "baseline"))
    target = load_user_object(c.law, scenario.source)
    if _is_factory(target):
        try:
            return ControlStep(target(context, **c.options))
        except TypeError as error:
            raise ScenarioError(scenario.source, "controller.options",
                                f"{c.law} could not be built with these options ({error})") from None
    if c.options:
        raise ScenarioError(scenario.source, "controller.options", f"{c.law} is a control function, not a "
                            "factory: it takes no options (make it a class or a function of (context, ...))")
    return ControlStep(target)


def paper_controller(context: ControllerContext, baseline: bool = False) -> Any:
    """The paper's predictor-based fixed-time controller (eq. 3, 5/11), or the baseline [25]."""
    from testbed.control.controller import BaselineController, FormationController

    c = context.scenario.controller
    common = dict(alpha=c.alpha, beta=c.beta, m=c.m, n=c.n, gamma=c.gamma,
                  boundary_layer=c.boundary_layer or None)
    if baseline:
        return BaselineController(context.adjacency, context.formation, signal=c.signal, **common)
    return FormationController(context.adjacency, context.formation, h=c.h, dt=context.dt, integral=c.integral,
                               sections=c.sections, signal=c.signal, **common)


def _is_factory(target: Callable) -> bool:
    if inspect.isclass(target):
        return True
    try:
        params = list(inspect.signature(target).parameters)
    except (TypeError, ValueError):
        return False
    return bool(params) and params[0] == "context"


def load_user_object(reference: str, scenario_source: str = "") -> Any:
    """Resolve ``"package.module:name"`` or ``"path/file.py:name"`` (relative to the scenario)."""
    module_part, _, name = reference.rpartition(":")
    if not module_part or not name:
        raise ScenarioError(scenario_source, "controller.law", f"{reference!r} must look like 'package.module:name' "
                            "or 'path/to/file.py:name'")
    if module_part.endswith(".py"):
        path = Path(module_part)
        if not path.is_absolute() and scenario_source:
            candidate = Path(scenario_source).parent / path
            path = candidate if candidate.is_file() else path
        if not path.is_file():
            raise ScenarioError(scenario_source, "controller.law", f"no file {module_part} (looked next to the "
                                "scenario and in the current directory)")
        spec = importlib.util.spec_from_file_location(f"user_controller_{path.stem}", path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    else:
        try:
            module = importlib.import_module(module_part)
        except ImportError as error:
            raise ScenarioError(scenario_source, "controller.law", f"cannot import {module_part} ({error}); "
                                "is it on PYTHONPATH?") from None
    try:
        return getattr(module, name)
    except AttributeError:
        raise ScenarioError(scenario_source, "controller.law", f"{module_part} has no {name!r}") from None
