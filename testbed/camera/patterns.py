"""Print-ready sheets: robot markers by ID, the landmark set, a circle grid for intrinsics.

Every sheet is A4 at true scale and carries its scale in words and a 100 mm ruler, so a user can
check the printer did not "fit to page". The marker drawings come from the marker design module
(``testbed.vision.markers``) through the same shapes interface the renderer uses.

Ink: the design's reflectances map linearly onto the printer's range, the design's black
(``markers.BLACK``) to full ink and its white (``markers.WHITE``) to bare paper.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from testbed.camera.scene import MarkerShapes
from testbed.camera.sheet import A4, Sheet, pdf_document

MARGIN = 12.0  # mm
RULER_LENGTH = 100.0  # mm
#: Asymmetric circle grid (OpenCV's CALIB_CB_ASYMMETRIC_GRID): points per row, rows, spacing (mm).
CIRCLE_GRID_SIZE = (4, 11)
CIRCLE_GRID_SPACING = 20.0
CIRCLE_GRID_DIAMETER = 13.0
#: Robot IDs on the committed sheets (``testbed patterns --robot-ids`` prints any others): the
#: first 100, enough for every shipped scenario, keep patterns/ a few megabytes.
DEFAULT_ROBOT_IDS = tuple(range(100))


def _ink(reflectance: float, black: float, white: float) -> float:
    """Grey level to print (0 black, 1 paper) for a design reflectance."""
    return float(min(1.0, max(0.0, (reflectance - black) / (white - black))))


def _design_levels() -> tuple[float, float]:
    from testbed.vision import markers

    return float(markers.BLACK), float(markers.WHITE)


def _header(sheet: Sheet, title: str, note: str | list[str]) -> float:
    """Title, scale statement and ruler at the top; returns the y (mm) where content may start."""
    y = MARGIN + 6.0
    sheet.text(MARGIN, y, title, size=6.0)
    y += 6.0
    sheet.text(MARGIN, y, "Print at 100 % (actual size, no 'fit to page'). Scale 1:1, units mm.", size=3.2)
    for line in [note] if isinstance(note, str) else note:
        y += 4.5
        sheet.text(MARGIN, y, line, size=3.2)
    y += 5.0
    return _ruler(sheet, MARGIN, y) + 6.0


def _ruler(sheet: Sheet, x0: float, y0: float) -> float:
    """A 100 mm ruler with mm ticks and cm labels; returns the y below it."""
    y_base = y0 + 6.0
    sheet.line(x0, y_base, x0 + RULER_LENGTH, y_base, 0.25, 0.0, tag="ruler")
    for k in range(int(RULER_LENGTH) + 1):
        tick = 4.0 if k % 10 == 0 else (2.8 if k % 5 == 0 else 1.8)
        sheet.line(x0 + k, y_base, x0 + k, y_base - tick, 0.15, 0.0)
        if k % 10 == 0:
            sheet.text(x0 + k, y_base + 3.6, f"{k // 10}", size=2.6, anchor="middle")
    sheet.text(x0 + RULER_LENGTH + 3.0, y_base, "cm: this bar must measure exactly 100 mm", size=3.0)
    return y_base + 4.0


def _page_coordinates(polygon: np.ndarray, cx: float, cy: float) -> np.ndarray:
    """Marker-plane polygon (K,2) m -> page mm, the marker's x axis (robot forward) pointing up."""
    mm = np.asarray(polygon, dtype=float) * 1000.0
    return np.column_stack([cx - mm[:, 1], cy - mm[:, 0]])


def _draw_marker(sheet: Sheet, shapes, cx: float, cy: float, card_radius_mm: float, label: str,
                 black: float, white: float, forward_arrow: bool) -> None:
    for polygon, reflectance in shapes:
        sheet.polygon(_page_coordinates(polygon, cx, cy), _ink(reflectance, black, white))
    sheet.circle_outline(cx, cy, card_radius_mm, width=0.12, grey=0.55)  # cutting line
    y = cy + card_radius_mm + 4.5
    sheet.text(cx, y, label, size=3.5, anchor="middle")
    if forward_arrow:
        tip = cy - card_radius_mm - 1.0
        sheet.polygon(np.array([[cx, tip - 3.0], [cx - 2.0, tip], [cx + 2.0, tip]]), 0.0)


def _grid_pages(items: list, diameter_mm: float, title: str, note: str, label, draw) -> list[Sheet]:
    cell_w = diameter_mm + 2.0
    cell_h = diameter_mm + 12.0
    cols = max(1, int((A4[0] - 2 * MARGIN) // cell_w))
    pages: list[Sheet] = []
    sheet = None
    y = x_start = 0.0
    col = 0
    rows_left = 0
    for item in items:
        if sheet is None or (col == 0 and rows_left == 0):
            sheet = Sheet()
            pages.append(sheet)
            top = _header(sheet, title + (f" ({len(pages)})" if len(items) > 1 else ""), note)
            rows_left = max(1, int((A4[1] - MARGIN - top) // cell_h))
            x_start = (A4[0] - cols * cell_w) / 2.0
            y = top + 4.0
            col = 0
        cx = x_start + (col + 0.5) * cell_w
        cy = y + diameter_mm / 2.0 + 4.0
        draw(sheet, item, cx, cy, label(item))
        col += 1
        if col == cols:
            col = 0
            rows_left -= 1
            y += cell_h
    return pages


def robot_marker_sheets(ids=None, shapes: MarkerShapes | None = None) -> list[Sheet]:
    """Pages of robot markers (default: every robot ID), forward (the robot's heading) up."""
    shapes = shapes or MarkerShapes()
    d = shapes.robot_marker_diameter * 1000.0
    note = (f"Robot markers: card {d:g} mm across (cut on the grey circle). Arrow = robot forward. "
            f"Glue flat, centred on the top of the robot.")
    return _marker_pages(shapes.robot, shapes.robot_ids if ids is None else ids, d, "E-puck robot markers",
                         note, "robot ID")


def landmark_sheets(ids=None, shapes: MarkerShapes | None = None) -> list[Sheet]:
    """Pages of floor landmarks (default: every landmark ID)."""
    shapes = shapes or MarkerShapes()
    d = shapes.landmark_diameter * 1000.0
    note = (f"Floor landmarks: card {d:g} mm across. Default layout: IDs 0-3 in the arena corners, "
            f"centres 50 mm from both walls, arrow along +x.")
    return _marker_pages(shapes.landmark, shapes.landmark_ids if ids is None else ids, d, "Floor landmarks",
                         note, "landmark ID")


def _marker_pages(polygons, ids, diameter_mm: float, title: str, note: str, kind: str) -> list[Sheet]:
    """Pages of markers drawn from ``polygons(id)``, each ``diameter_mm`` across, labelled "<kind> <id>"."""
    black, white = _design_levels()

    def draw(sheet, marker_id, cx, cy, label):
        _draw_marker(sheet, polygons(marker_id), cx, cy, diameter_mm / 2.0, label, black, white, True)

    return _grid_pages(list(ids), diameter_mm, title, note, lambda i: f"{kind} {i}", draw)


def circle_grid_points(size=CIRCLE_GRID_SIZE, spacing: float = CIRCLE_GRID_SPACING) -> np.ndarray:
    """Object points (rows*cols, 3) in mm of OpenCV's asymmetric grid, in detection order."""
    cols, rows = size
    return np.array([[(2 * j + i % 2) * spacing, i * spacing, 0.0] for i in range(rows) for j in range(cols)])


def circle_grid_sheet(size=CIRCLE_GRID_SIZE, spacing: float = CIRCLE_GRID_SPACING,
                      diameter: float = CIRCLE_GRID_DIAMETER) -> Sheet:
    """An asymmetric circle grid for ``cv2.findCirclesGrid(..., cv2.CALIB_CB_ASYMMETRIC_GRID)``."""
    sheet = Sheet()
    cols, rows = size
    note = [f"Asymmetric circle grid {cols} x {rows} (OpenCV CALIB_CB_ASYMMETRIC_GRID), circles {diameter:g} mm.",
            f"Spacing s = {spacing:g} mm: circle j of row i is at ((2 j + i mod 2) s, i s). Glue flat on card.",
            f"Calibrate: testbed calibrate-intrinsics IMAGES --grid {cols}x{rows} --spacing {spacing / 1000:g}"]
    top = _header(sheet, "Camera calibration circle grid", note)
    pts = circle_grid_points(size, spacing)
    w = pts[:, 0].max()
    h = pts[:, 1].max()
    x0 = (A4[0] - w) / 2.0
    y0 = top + (A4[1] - MARGIN - top - h) / 2.0
    a = np.linspace(0.0, 2.0 * np.pi, 128, endpoint=False)
    ring = np.column_stack([np.cos(a), np.sin(a)]) * diameter / 2.0
    for x, y, _ in pts:
        sheet.polygon(ring + (x0 + x, y0 + y), 0.0)
    return sheet


def write_patterns(out_dir: str | Path, png: bool = False, dpi: int = 300, robot_ids=DEFAULT_ROBOT_IDS) -> list[Path]:
    """Write every sheet into ``out_dir`` (SVG per page, one PDF per set, optional PNG per page):
    the robot markers ``robot_ids``, every landmark, the circle grid."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    sets = [("robot-markers", robot_marker_sheets(list(robot_ids))), ("landmarks", landmark_sheets()),
            ("circle-grid", [circle_grid_sheet()])]
    for name, pages in sets:
        pdf = out / f"{name}.pdf"
        pdf.write_bytes(pdf_document(pages))
        written.append(pdf)
        for k, page in enumerate(pages, start=1):
            stem = name if len(pages) == 1 else f"{name}-{k}"
            svg = out / f"{stem}.svg"
            svg.write_text(page.to_svg())
            written.append(svg)
            if png:
                p = out / f"{stem}.png"
                p.write_bytes(page.to_png(dpi))
                written.append(p)
    return written


def sheets_per_set() -> dict[str, int]:
    """Number of pages in each set (for documentation and checks)."""
    return {"robot-markers": len(robot_marker_sheets(list(DEFAULT_ROBOT_IDS))), "landmarks": len(landmark_sheets()), "circle-grid": 1}


__all__ = ["robot_marker_sheets", "landmark_sheets", "circle_grid_sheet", "circle_grid_points", "write_patterns",
           "RULER_LENGTH"]
