"""Figures like the paper's: annotated camera snapshots at fixed times (Figs. 10, 13), XY
trajectories (Figs. 11, 14) and states against time (Figs. 12, 15), plus the formation error
against the bound and the loop delay per robot.

Annotation draws, on the camera image (or on a plain top view when the run has no images),
each detection's position and heading, its robot number, the formation targets placed around
the robots' current centre, and the time.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from testbed.loop.runlog import LogData

ROBOT_COLOURS_BGR = [(40, 40, 230), (40, 170, 40), (230, 90, 30), (0, 180, 230), (200, 60, 200),
                     (200, 200, 0), (90, 90, 90), (0, 120, 255)]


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
            cv2.drawMarker(canvas, (int(p[0]), int(p[1])), colour, cv2.MARKER_TILTED_CROSS, int(14 * scale), thick)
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
                    cv2.FONT_HERSHEY_SIMPLEX, 0.6 * scale, colour, thick)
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

    return plt


def snapshot_grid(snapshots: list[tuple[float, np.ndarray]], path: Path, title: str) -> None:
    """Figs. 10 / 13: annotated pictures at fixed times, two rows of three."""
    plt = _plt()
    cols = min(3, max(1, len(snapshots)))
    rows = int(np.ceil(len(snapshots) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.0 * rows + 0.4), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, (t, image) in zip(axes.ravel(), snapshots):
        ax.imshow(image[:, :, ::-1])
        ax.set_title(f"{t:.0f} s")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def trajectories(log: LogData, path: Path, arena: tuple[float, float], marks: list[float], title: str) -> None:
    """Figs. 11 / 14: XY paths from black dots (start) to blue squares (end), marks at given times."""
    plt = _plt()
    truth = log.table("truth")
    n = log.n_robots
    t = truth[:, 0]
    fig, ax = plt.subplots(figsize=(5.6, 5.4))
    w, h = arena
    ax.add_patch(plt.Rectangle((-w / 2, -h / 2), w, h, fill=False, lw=1.5, color="0.3"))
    mark_styles = ["r^", "g^", "c^", "m^", "y^", "k^"]
    for i in range(n):
        x, y = truth[:, 1 + 3 * i], truth[:, 2 + 3 * i]
        line, = ax.plot(x, y, lw=1.2, label=f"robot {i + 1}")
        ax.plot(x[0], y[0], "ko", ms=6)
        ax.plot(x[-1], y[-1], "bs", ms=7)
        for k, tm in enumerate(marks):
            j = np.searchsorted(t, tm)
            if j < len(t):
                ax.plot(x[j], y[j], mark_styles[k % len(mark_styles)], ms=6,
                        label=f"t = {tm:g} s" if i == 0 else None)
    ax.set_xlim(-w / 2 - 0.02, w / 2 + 0.02)
    ax.set_ylim(-h / 2 - 0.02, h / 2 + 0.02)
    ax.set_aspect("equal")
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")
    ax.set_title(title)
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def states(log: LogData, path: Path, title: str) -> None:
    """Figs. 12 / 15: every robot's x and y against time."""
    plt = _plt()
    truth = log.table("truth")
    n = log.n_robots
    t = truth[:, 0]
    fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for i in range(n):
        axes[0].plot(t, truth[:, 1 + 3 * i], label=f"x{i + 1}")
        axes[1].plot(t, truth[:, 2 + 3 * i], label=f"y{i + 1}")
    axes[0].set_ylabel("x (m)")
    axes[1].set_ylabel("y (m)")
    axes[1].set_xlabel("t (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=n, loc="upper right")
    axes[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def formation_error(t: np.ndarray, worst: np.ndarray, tolerance: float, bound: float | None,
                    settle: float | None, path: Path, title: str) -> None:
    """Worst pairwise formation error against time, with the tolerance and the bound."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.4))
    ax.semilogy(t, np.maximum(worst, 1e-5) * 1000, lw=1.2, label="worst pairwise error")
    ax.axhline(tolerance * 1000, color="g", ls="--", lw=1, label=f"tolerance {tolerance * 100:g} cm")
    if bound is not None and np.isfinite(bound):
        ax.axvline(bound, color="r", ls=":", lw=1.2, label=f"bound {bound:.1f} s")
    if settle is not None and np.isfinite(settle):
        ax.axvline(settle, color="k", ls="-", lw=0.8, label=f"reached {settle:.1f} s")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("error (mm)")
    ax.set_title(title)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def delays(log: LogData, added: float, path: Path, title: str) -> None:
    """Loop delay per robot (command apply time minus exposure time) as histograms."""
    plt = _plt()
    commands = log.table("commands")
    cols = log.columns["commands"]
    robot, delay = commands[:, cols.index("robot")], commands[:, cols.index("delay")]
    fig, ax = plt.subplots(figsize=(7, 3.2))
    drawn = 0
    for i in range(1, log.n_robots + 1):
        d = delay[(robot == i) & np.isfinite(delay)] - added
        if d.size:
            ax.hist(d * 1000, bins=40, histtype="step", lw=1.2, label=f"robot {i}")
            drawn += 1
    if not drawn:
        ax.text(0.5, 0.5, "apply times unknown (real robots): see testbed measure-delay",
                ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel(f"inherent loop delay (ms){' beyond the added ' + format(added, 'g') + ' s' if added else ''}")
    ax.set_ylabel("commands")
    ax.set_title(title)
    if drawn:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
