"""Figures like the paper's, sized for print (7 in wide, 8-9 pt text at 200 dpi):

* ``snapshots.png``: annotated camera pictures at fixed times, the final state last (Figs. 10, 13);
* ``trajectories.png``: XY paths (Figs. 11, 14);
* ``states.png``: every robot's x and y against time (Figs. 12, 15);
* ``error.png``: the worst pairwise formation error against the tolerance and the bound, and each
  robot's own deviation from its place in the formation;
* ``commands.png``: each robot's wheel commands against time, with the periods in saturation;
* ``delays.png``: the loop delay per robot.

Robot i has the same colour in every figure and on the annotated pictures (:func:`robot_colour`).
The time axes mark the run's events (markers lost, robots stopped, frames dropped and whatever
else ``events.csv`` holds) and the contacts between robots, found from the true poses.

Annotation draws, on the camera image (or on a plain top view when the run has no images),
each detection's position and heading, its robot number, the formation targets placed around
the robots' current centre, and the time.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from testbed.loop.runlog import LogData

#: Robot i (0-based) in every figure: matplotlib's "tab10" colours, as RGB in 0..1.
ROBOT_COLOURS_RGB = [(0.122, 0.467, 0.706), (1.0, 0.498, 0.055), (0.173, 0.627, 0.173), (0.839, 0.153, 0.157),
                     (0.580, 0.404, 0.741), (0.549, 0.337, 0.294), (0.890, 0.467, 0.761), (0.498, 0.498, 0.498),
                     (0.737, 0.741, 0.133), (0.090, 0.745, 0.812)]
#: The same colours for OpenCV drawing (BGR, 0..255).
ROBOT_COLOURS_BGR = [tuple(int(round(255 * c)) for c in rgb[::-1]) for rgb in ROBOT_COLOURS_RGB]

#: Print size: a full-width figure of a two-column paper.
WIDTH_IN = 7.0
DPI = 200
#: Width (px) the camera pictures are reduced to before they go into the snapshot grid (they
#: print about 2.3 in wide: 460 px is 200 dpi), so the figure stays small and quick to write.
SNAPSHOT_PIXELS = 560


def robot_colour(i: int) -> tuple[float, float, float]:
    """RGB colour of robot ``i`` (0-based row; robot number i + 1)."""
    return ROBOT_COLOURS_RGB[i % len(ROBOT_COLOURS_RGB)]


class TopView:
    """A plain overhead drawing of the arena: ``to_pixels(xy (M, 2))`` -> (M, 2) px."""

    def __init__(self, width: float, height: float, pixels: int = 600, margin: int = 20) -> None:
        self.scale = (pixels - 2 * margin) / max(width, height)
        self.size = (int(round(height * self.scale)) + 2 * margin, int(round(width * self.scale)) + 2 * margin)
        self.origin = np.array([self.size[1] / 2, self.size[0] / 2])
        self.arena = (width, height)

    def to_pixels(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        return self.origin + xy * np.array([self.scale, -self.scale])

    def blank(self) -> np.ndarray:
        import cv2

        image = np.full((*self.size, 3), 235, dtype=np.uint8)
        w, h = self.arena
        corners = self.to_pixels([[-w / 2, -h / 2], [w / 2, h / 2]]).astype(int)
        cv2.rectangle(image, tuple(corners[0]), tuple(corners[1]), (255, 255, 255), -1)
        cv2.rectangle(image, tuple(corners[0]), tuple(corners[1]), (60, 60, 60), 2)
        return image


def annotate(image: np.ndarray | None, to_pixels, view: TopView, t: float, poses: np.ndarray, seen: np.ndarray,
             targets: np.ndarray | None = None, label: str = "") -> np.ndarray:
    """A BGR picture of one frame: detections (poses (N, 3), seen (N,)), targets (N, 2), time."""
    import cv2

    if image is None:
        canvas, to_px = view.blank(), view.to_pixels
    else:
        canvas = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image.copy()
        to_px = to_pixels
    scale = max(canvas.shape[:2]) / 720.0
    thick = max(1, int(round(2 * scale)))
    if targets is not None:
        for i, p in enumerate(to_px(targets)):
            colour = ROBOT_COLOURS_BGR[i % len(ROBOT_COLOURS_BGR)]
            cv2.drawMarker(canvas, (int(p[0]), int(p[1])), colour, cv2.MARKER_TILTED_CROSS, int(18 * scale), thick)
    for i in range(len(poses)):
        if not seen[i]:
            continue
        colour = ROBOT_COLOURS_BGR[i % len(ROBOT_COLOURS_BGR)]
        x, y, th = poses[i]
        centre = to_px([[x, y]])[0]
        tip = to_px([[x + 0.05 * np.cos(th), y + 0.05 * np.sin(th)]])[0]
        rim = to_px([[x + 0.037, y]])[0]
        radius = max(3, int(abs(rim[0] - centre[0])))
        cv2.circle(canvas, (int(centre[0]), int(centre[1])), radius, colour, thick)
        cv2.arrowedLine(canvas, (int(centre[0]), int(centre[1])), (int(tip[0]), int(tip[1])), colour, thick,
                        tipLength=0.3)
        cv2.putText(canvas, str(i + 1), (int(centre[0] + radius), int(centre[1] - radius)),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.9 * scale, colour, thick + 1)
    text = f"t = {t:5.1f} s" + (f"  {label}" if label else "")
    cv2.putText(canvas, text, (int(10 * scale), int(30 * scale)), cv2.FONT_HERSHEY_SIMPLEX, 0.8 * scale,
                (0, 0, 0), thick + 2)
    cv2.putText(canvas, text, (int(10 * scale), int(30 * scale)), cv2.FONT_HERSHEY_SIMPLEX, 0.8 * scale,
                (255, 255, 255), thick)
    return canvas


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 8, "axes.titlesize": 9, "axes.labelsize": 8, "legend.fontsize": 7,
                         "xtick.labelsize": 7, "ytick.labelsize": 7, "lines.linewidth": 1.0,
                         "savefig.dpi": DPI, "figure.dpi": DPI, "path.simplify": True,
                         "path.simplify_threshold": 0.5, "agg.path.chunksize": 10000})
    return plt


def _margins(fig, left: float, right: float, top: float, bottom: float, hspace: float = 0.2) -> None:
    """Fixed margins in inches (instead of ``tight_layout``, which draws the figure once more to
    measure it: a third of the time of writing these figures)."""
    w, h = fig.get_size_inches()
    fig.subplots_adjust(left=left / w, right=1 - right / w, top=1 - top / h, bottom=bottom / h, hspace=hspace)


def _save(fig, path: Path) -> None:
    # zlib level 3 instead of 6: a fifth of the time to encode, files about 10 % larger
    fig.savefig(path, dpi=DPI, pil_kwargs={"compress_level": 3})
    import matplotlib.pyplot as plt

    plt.close(fig)


def _robot_handles(plt, n: int, **style):
    from matplotlib.lines import Line2D

    style = {"lw": 1.5, **style}
    return [Line2D([], [], color=robot_colour(i), label=f"robot {i + 1}", **style) for i in range(n)]


# --------------------------------------------------------------------------------- events
def run_events(log: LogData) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """The logged events as [(name, times (K,), robots (K,); robot 0 = the whole loop)], by name."""
    from testbed.loop.runlog import EVENT_CODES

    if "events" not in log.arrays or not len(log.table("events")):
        return []
    table = log.table("events")
    cols = log.columns["events"]
    t, robot = table[:, cols.index("t")], table[:, cols.index("robot")].astype(int)
    names = {code: name for name, code in EVENT_CODES.items()}
    codes = table[:, cols.index("code")].astype(int)
    out = []
    for code in np.unique(codes):
        keep = codes == code
        out.append((names.get(int(code), f"event {int(code)}").replace("_", " "), t[keep], robot[keep]))
    return out


def contact_intervals(truth: np.ndarray, body_radius: float,
                      tolerance: float = 0.0005) -> list[tuple[float, float, int, int]]:
    """Periods when two robots touch (centres closer than two body radii plus ``tolerance``: the
    contact engine holds touching bodies a few micrometres apart or overlapping), from the true
    poses (truth table (T, 1 + 3N)): [(start s, end s, robot a, robot b)], robots numbered from 1."""
    t = truth[:, 0]
    n = (truth.shape[1] - 1) // 3
    xy = truth[:, 1:].reshape(len(t), n, 3)[:, :, :2]
    out = []
    for a in range(n):
        for b in range(a + 1, n):
            touching = np.linalg.norm(xy[:, a] - xy[:, b], axis=1) < 2 * body_radius + tolerance
            if not touching.any():
                continue
            edges = np.flatnonzero(np.diff(np.concatenate(([0], touching.astype(np.int8), [0]))))
            for s, e in zip(edges[::2], edges[1::2]):
                out.append((float(t[s]), float(t[min(e, len(t) - 1)]), a + 1, b + 1))
    return out


#: One symbol per kind of event (testbed.loop.runlog.EVENT_CODES), so every kind can be told apart.
_EVENT_STYLE = {"marker lost": "v", "marker found": "^", "robot stopped": "s", "frame dropped": "|",
                "localisation stale": "x", "command lost": "d", "all stopped": "X", "run started": ">",
                "run terminated": "P", "run interrupted": "P", "run failed": "P", "robot unreachable": "<",
                "robot back": "o", "robot resync": "*", "robot restarted": "p", "stop unacknowledged": "8",
                "stop failed": "H", "command applied again": "+",
                "robot contact": "D"}


def unreachable_intervals(events, t_end: float) -> list[tuple[float, float, int]]:
    """Periods a robot was unreachable: from each ``robot unreachable`` to its next ``robot back``
    (or ``t_end``), from :func:`run_events` output; [(start s, end s, robot 1..N)]."""
    lost = {name: (t, r) for name, t, r in events}.get("robot unreachable", ((), ()))
    back = {name: (t, r) for name, t, r in events}.get("robot back", ((), ()))
    out = []
    for robot in sorted(set(int(r) for r in lost[1])):
        downs = sorted(float(t) for t, r in zip(*lost) if int(r) == robot)
        ups = sorted(float(t) for t, r in zip(*back) if int(r) == robot)
        for start in downs:
            if out and out[-1][2] == robot and out[-1][1] > start:
                continue  # still unreachable: a repeated report of the same period
            end = next((u for u in ups if u >= start), t_end)
            out.append((start, end, robot))
    return out


def mark_events(ax, events, contacts, handles: dict) -> None:
    """Contacts as grey spans and events as symbols along the top of a time axis; adds one
    legend entry per kind to ``handles`` {label: artist}."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    for start, end, a, b in contacts:
        ax.axvspan(start, max(end, start + 0.05), color="0.6", alpha=0.35, lw=0, zorder=0)
        ax.text(0.5 * (start + end), 0.02, f"{a}-{b}", transform=ax.get_xaxis_transform(), ha="center",
                va="bottom", fontsize=6, color="0.3")
    if contacts:
        handles.setdefault("contact between robots", Patch(color="0.6", alpha=0.35, lw=0))
    t_end = ax.get_xlim()[1]
    for start, end, robot in unreachable_intervals(events, t_end):
        ax.axvspan(start, max(end, start + 0.05), facecolor="none", edgecolor=robot_colour(robot - 1),
                   hatch="////", lw=0, alpha=0.6, zorder=0)
        handles.setdefault("robot unreachable",
                           Patch(facecolor="none", edgecolor="0.3", hatch="////", lw=0))
    transform = ax.get_xaxis_transform()
    for name, times, robots in events:
        if name in ("robot unreachable", "robot back"):
            continue  # drawn as the hatched periods above
        marker = _EVENT_STYLE.get(name, "*")
        colours = [robot_colour(r - 1) if r > 0 else (0, 0, 0) for r in robots]
        ax.scatter(times, np.full(len(times), 0.97), marker=marker, s=14, c=colours, transform=transform,
                   clip_on=False, zorder=5, linewidths=0.8)
        handles.setdefault(name, Line2D([], [], ls="", marker=marker, color="k", ms=4))


# --------------------------------------------------------------------------------- figures
def snapshot_grid(snapshots: list[tuple[float, np.ndarray]], path: Path, title: str, n_robots: int = 0,
                  with_targets: bool = True) -> None:
    """Figs. 10 / 13: annotated pictures at fixed times, three to a row, the last one the final state."""
    import cv2

    plt = _plt()
    from matplotlib.lines import Line2D

    cols = min(3, max(1, len(snapshots)))
    rows = int(np.ceil(len(snapshots) / cols))
    h, w = snapshots[0][1].shape[:2] if snapshots else (1, 1)
    panel_w = WIDTH_IN / cols
    fig, axes = plt.subplots(rows, cols, figsize=(WIDTH_IN, rows * panel_w * h / w + 0.75), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for k, (ax, (t, image)) in enumerate(zip(axes.ravel(), snapshots)):
        small = cv2.resize(image, (SNAPSHOT_PIXELS, int(round(SNAPSHOT_PIXELS * image.shape[0] / image.shape[1]))),
                           interpolation=cv2.INTER_AREA)
        ax.imshow(small[:, :, ::-1], interpolation="antialiased")
        final = k == len(snapshots) - 1
        ax.set_title(f"{t:.1f} s" + (" (final)" if final else ""), pad=2)
    handles = _robot_handles(plt, n_robots, ls="", marker="o", mfc="none", ms=6)
    handles.append(Line2D([], [], ls="", marker="o", mfc="none", mec="k", ms=6,
                          label="detected marker, arrow: heading"))
    if with_targets:
        handles.append(Line2D([], [], ls="", marker="x", color="k", ms=6, label="formation target (same colour)"))
    fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 4), frameon=False)
    fig.suptitle(title, y=0.995)
    fig.subplots_adjust(left=0.01, right=0.99, top=1 - 0.3 / fig.get_figheight(), bottom=0.45 / fig.get_figheight(),
                        wspace=0.03, hspace=0.12)
    _save(fig, path)


def trajectories(log: LogData, path: Path, arena: tuple[float, float], marks: list[float], title: str) -> None:
    """Figs. 11 / 14: XY paths from start (circle) to end (square), in each robot's colour, with
    the positions at the given times (black triangles)."""
    plt = _plt()
    from matplotlib.lines import Line2D

    truth = log.table("truth")
    n = log.n_robots
    t = truth[:, 0]
    w, h = arena
    fig, ax = plt.subplots(figsize=(WIDTH_IN * 0.62, (WIDTH_IN * 0.62 - 1.5) * h / w + 0.75))
    ax.add_patch(plt.Rectangle((-w / 2, -h / 2), w, h, fill=False, lw=1.2, color="0.3"))
    mark_symbols = ["^", "v", "D", "p", "h", "*"]
    for i in range(n):
        c = robot_colour(i)
        x, y = truth[:, 1 + 3 * i], truth[:, 2 + 3 * i]
        ax.plot(x, y, lw=1.1, color=c)
        ax.plot(x[0], y[0], "o", ms=5, mfc="white", mec=c, mew=1.3)
        ax.plot(x[-1], y[-1], "s", ms=5, color=c)
        ax.annotate(str(i + 1), (x[0], y[0]), xytext=(4, 4), textcoords="offset points", color=c, fontsize=7)
        for k, tm in enumerate(marks):
            j = np.searchsorted(t, tm)
            if j < len(t):
                ax.plot(x[j], y[j], mark_symbols[k % len(mark_symbols)], ms=4.5, color="k", mfc="none", mew=0.9)
    ax.set_xlim(-w / 2 - 0.02, w / 2 + 0.02)
    ax.set_ylim(-h / 2 - 0.02, h / 2 + 0.02)
    ax.set_aspect("equal")
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")
    ax.set_title(title)
    robots = ax.legend(handles=_robot_handles(plt, n), loc="upper left", bbox_to_anchor=(1.02, 1.0),
                       title="robots", frameon=False)
    ax.add_artist(robots)
    symbols = [Line2D([], [], ls="", marker="o", mfc="white", mec="k", ms=5, label="start"),
               Line2D([], [], ls="", marker="s", color="k", ms=5, label=f"end ({t[-1]:.0f} s)" if len(t) else "end")]
    symbols += [Line2D([], [], ls="", marker=mark_symbols[k % len(mark_symbols)], color="k", mfc="none", ms=4.5,
                       label=f"t = {tm:g} s") for k, tm in enumerate(marks)]
    ax.legend(handles=symbols, loc="lower left", bbox_to_anchor=(1.02, 0.0), title="positions", frameon=False)
    _margins(fig, left=0.6, right=1.55, top=0.3, bottom=0.45)
    _save(fig, path)


def states(log: LogData, path: Path, title: str, body_radius: float = 0.037) -> None:
    """Figs. 12 / 15: every robot's x and y against time, events and contacts marked."""
    plt = _plt()
    truth = log.table("truth")
    n = log.n_robots
    t = truth[:, 0]
    fig, axes = plt.subplots(2, 1, figsize=(WIDTH_IN, 3.6), sharex=True)
    events, contacts = run_events(log), contact_intervals(truth, body_radius)
    extra: dict = {}
    for i in range(n):
        axes[0].plot(t, truth[:, 1 + 3 * i], color=robot_colour(i))
        axes[1].plot(t, truth[:, 2 + 3 * i], color=robot_colour(i))
    for ax in axes:
        mark_events(ax, events, contacts, extra)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("x (m)")
    axes[1].set_ylabel("y (m)")
    axes[1].set_xlabel("t (s)")
    axes[1].set_xlim(t[0] if len(t) else 0, t[-1] if len(t) else 1)
    axes[0].set_title(title)
    handles = _robot_handles(plt, n) + list(extra.values())
    labels = [f"robot {i + 1}" for i in range(n)] + list(extra)
    fig.legend(handles, labels, loc="center right", frameon=False)
    _margins(fig, left=0.6, right=1.75, top=0.3, bottom=0.45, hspace=0.12)
    _save(fig, path)


def formation_error(t: np.ndarray, worst: np.ndarray, tolerance: float, bound: float | None,
                    settle: float | None, path: Path, title: str, deviation: np.ndarray | None = None,
                    log: LogData | None = None, body_radius: float = 0.037) -> None:
    """Worst pairwise formation error against time, with the tolerance and the bound; below it,
    each robot's deviation (T, N) from its place in the formation around the robots' centre."""
    plt = _plt()
    rows = 2 if deviation is not None else 1
    fig, axes = plt.subplots(rows, 1, figsize=(WIDTH_IN, 2.0 * rows + 0.6), sharex=True, squeeze=False)
    axes = axes[:, 0]
    ax = axes[0]
    ax.semilogy(t, np.maximum(worst, 1e-5) * 1000, lw=1.2, color="k", label="worst pairwise error")
    ax.axhline(tolerance * 1000, color="g", ls="--", lw=1, label=f"tolerance {tolerance * 100:g} cm")
    end = float(t[-1]) if len(t) else 0.0
    if bound is not None and np.isfinite(bound):
        if bound <= end:
            ax.axvline(bound, color="r", ls=":", lw=1.2, label=f"settling bound {bound:.1f} s")
        else:  # said, not drawn: stretching the axis to it would squeeze the run
            ax.plot([], [], color="r", ls=":", lw=1.2, label=f"bound {bound:.1f} s (after the end)")
    if settle is not None and np.isfinite(settle):
        ax.axvline(settle, color="g", ls="-", lw=0.8, label=f"reached {settle:.1f} s")
    ax.set_ylabel("error (mm)")
    ax.set_title(title)
    extra: dict = {}
    if log is not None:
        events, contacts = run_events(log), contact_intervals(log.table("truth"), body_radius)
        for a in axes:
            mark_events(a, events, contacts, extra)
    handles, labels = ax.get_legend_handles_labels()
    ax.legend(handles + list(extra.values()), labels + list(extra), loc="upper left", bbox_to_anchor=(1.01, 1.0),
              frameon=False)
    if deviation is not None:
        for i in range(deviation.shape[1]):
            axes[1].semilogy(t, np.maximum(deviation[:, i], 1e-5) * 1000, color=robot_colour(i), label=f"robot {i + 1}")
        axes[1].axhline(tolerance * 1000 / 2, color="g", ls="--", lw=1, label="half the tolerance")
        axes[1].set_ylabel("deviation (mm)")
        axes[1].legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False,
                       title="each robot's deviation\nfrom its place in the\nformation")
    from matplotlib.ticker import LogLocator

    for a in axes:
        a.grid(alpha=0.3, which="major")
        # minor ticks at 2 and 5 of each decade, not at 2..9: over the errors' six decades the
        # default makes some ninety tick artists, two thirds of the time this figure takes
        a.yaxis.set_minor_locator(LogLocator(base=10.0, subs=(2.0, 5.0)))
    axes[-1].set_xlabel("t (s)")
    axes[-1].set_xlim(t[0] if len(t) else 0, t[-1] if len(t) else 1)
    _margins(fig, left=0.65, right=1.9, top=0.3, bottom=0.45, hspace=0.12)
    _save(fig, path)


def wheel_commands(log: LogData, path: Path, title: str, wheel_limit: float | None = None,
                   body_radius: float = 0.037) -> None:
    """Each robot's wheel commands (left solid, right dashed, steps/s) against time; the periods
    in which the command was saturated (cut to the speed limits) shaded in the robot's colour."""
    plt = _plt()
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    commands = log.table("commands")
    cols = log.columns["commands"]
    n = log.n_robots
    robot = commands[:, cols.index("robot")].astype(int)
    t = commands[:, cols.index("t_exposure")]
    fig, axes = plt.subplots(n, 1, figsize=(WIDTH_IN, 0.95 * n + 0.9), sharex=True, squeeze=False)
    axes = axes[:, 0]
    events, contacts = run_events(log), contact_intervals(log.table("truth"), body_radius)
    extra: dict = {}
    for i in range(n):
        ax = axes[i]
        c = robot_colour(i)
        rows = robot == i + 1
        ti = t[rows]
        left, right = commands[rows, cols.index("left")], commands[rows, cols.index("right")]
        sat = commands[rows, cols.index("saturated")] > 0
        ax.fill_between(ti, 0, 1, where=sat, step="post", color=c, alpha=0.18, lw=0, transform=ax.get_xaxis_transform())
        ax.step(ti, left, where="post", color=c, lw=0.9)
        ax.step(ti, right, where="post", color=c, lw=0.9, ls="--")
        top = max(float(np.max(np.abs(np.concatenate((left, right))))) if len(left) else 0.0, 1.0) * 1.25
        if wheel_limit and wheel_limit <= top:
            for s in (-1, 1):
                ax.axhline(s * wheel_limit, color="0.4", lw=0.6, ls=":")
        ax.set_ylim(-top, top)
        share = 100 * sat.mean() if len(sat) else 0.0
        ax.text(1.005, 0.5, f"robot {i + 1}\n{share:.0f} % sat.", transform=ax.transAxes, va="center", fontsize=7,
                color=c)
        mark_events(ax, events, contacts, extra)
        ax.grid(alpha=0.3)
    axes[n // 2].set_ylabel("wheel speed (steps/s)")
    axes[-1].set_xlabel("t (s)")
    span = log.table("truth")[:, 0]
    if len(span):
        axes[-1].set_xlim(span[0], span[-1])
    axes[0].set_title(title)
    handles = [Line2D([], [], color="k", lw=0.9, label="left wheel"),
               Line2D([], [], color="k", lw=0.9, ls="--", label="right wheel"),
               Patch(color="0.5", alpha=0.3, lw=0, label="saturated (speed limits)")]
    shown = [a.get_ylim()[1] for a in axes]
    if wheel_limit and any(wheel_limit <= top for top in shown):
        handles.append(Line2D([], [], color="0.4", lw=0.6, ls=":", label=f"firmware limit {wheel_limit:g}"))
    handles += [Line2D([], [], **({"ls": "", "marker": h.get_marker(), "color": "k", "ms": 4}
                                  if isinstance(h, Line2D) else {"color": "0.6", "lw": 4}), label=name)
                for name, h in extra.items()]
    fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 5), frameon=False)
    _margins(fig, left=0.75, right=0.8, top=0.3, bottom=0.75, hspace=0.18)
    _save(fig, path)


def delays(log: LogData, added: float, path: Path, title: str) -> None:
    """Loop delay per robot (command apply time minus exposure time) as histograms."""
    plt = _plt()
    commands = log.table("commands")
    cols = log.columns["commands"]
    robot, delay = commands[:, cols.index("robot")], commands[:, cols.index("delay")]
    fig, ax = plt.subplots(figsize=(WIDTH_IN * 0.7, 2.4))
    drawn = 0
    for i in range(1, log.n_robots + 1):
        d = delay[(robot == i) & np.isfinite(delay)] - added
        if d.size:
            ax.hist(d * 1000, bins=40, histtype="step", lw=1.2, color=robot_colour(i - 1), label=f"robot {i}")
            drawn += 1
    if not drawn:
        ax.text(0.5, 0.5, "apply times unknown (real robots): see testbed measure-delay",
                ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel(f"inherent loop delay (ms){' beyond the added ' + format(added, 'g') + ' s' if added else ''}")
    ax.set_ylabel("commands")
    ax.set_title(title)
    if drawn:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    _margins(fig, left=0.6, right=0.9, top=0.3, bottom=0.45)
    _save(fig, path)


def write_run_figures(scenario, folder: Path, data: LogData, formation, report: dict, snapshots: list) -> dict:
    """The figures of a run folder; returns {name: path relative to the folder}.

    Drawn by two processes at once where the system can fork (half the wall time on two cores):
    each figure is independent, and the child only draws and writes its files."""
    from testbed.loop.report import formation_errors, settling_time

    out = Path(folder) / "figures"
    out.mkdir(exist_ok=True)
    title = scenario.name
    radius = scenario.robots.body_radius
    errors = formation_errors(data.table("truth"), formation, scenario.controller.control_point)
    settle = settling_time(errors["t"], errors["worst_pair"], scenario.report.tolerance)
    marks = [10.0] if scenario.formation.shape == "polygon" else [10.0 * k for k in range(1, 7)]
    jobs = {}  # name -> drawing, heaviest first
    if snapshots:
        jobs["snapshots"] = lambda: snapshot_grid(snapshots, out / "snapshots.png", f"{title}: camera view",
                                                  scenario.n_robots)
    jobs["error"] = lambda: formation_error(errors["t"], errors["worst_pair"], scenario.report.tolerance,
                                            report.get("bound"), settle, out / "error.png",
                                            f"{title}: formation error", errors["deviation"], data, radius)
    jobs["commands"] = lambda: wheel_commands(data, out / "commands.png", f"{title}: wheel commands",
                                              scenario.limits.max_wheel_steps, radius)
    jobs["states"] = lambda: states(data, out / "states.png", f"{title}: states against time", radius)
    jobs["trajectories"] = lambda: trajectories(data, out / "trajectories.png",
                                                (scenario.arena.width, scenario.arena.height),
                                                [m for m in marks if m < scenario.duration], f"{title}: positions")
    jobs["delays"] = lambda: delays(data, scenario.delays.added, out / "delays.png", f"{title}: loop delay per robot")
    _plt()  # imported once, before a fork, so both processes have it
    _draw_in_two_processes(list(jobs.values()))
    order = ("snapshots", "trajectories", "states", "error", "commands", "delays")
    return {name: f"figures/{name}.png" for name in order if name in jobs}


def _draw_in_two_processes(jobs: list) -> None:
    """Run the drawing jobs, every other one in a forked child; a job the child could not draw
    is drawn here afterwards (so a failure to fork or in the child costs only time)."""
    import os

    mine, theirs = jobs[1::2], jobs[0::2]
    pid = None
    if hasattr(os, "fork") and len(jobs) > 1 and os.environ.get("TESTBED_SERIAL_FIGURES") != "1":
        import sys

        sys.stdout.flush()
        sys.stderr.flush()
        try:
            pid = os.fork()
        except OSError:
            pid = None
        if pid == 0:  # the child: draw, write, and leave without running the parent's exit handlers
            code = 0
            try:
                for job in theirs:
                    job()
            except BaseException:
                code = 1
            finally:
                os._exit(code)
    if pid is None:
        mine = jobs
    for job in mine:
        job()
    if pid is not None:
        _, status = os.waitpid(pid, 0)
        if status != 0:
            for job in theirs:
                job()
