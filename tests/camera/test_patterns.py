"""Printable sheets: true scale in SVG, PDF and PNG, detectable calibration grid, committed copies."""

import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from testbed.camera import patterns
from testbed.camera.sheet import PT_PER_MM, pdf_document
from testbed.vision import markers

ROOT = Path(__file__).resolve().parents[2]


def _svg_paths(svg: str):
    for m in re.finditer(r'<path(?: id="(\w+)")? d="([^"]+)" fill="([^"]+)"', svg):
        nums = np.array([float(v) for v in re.findall(r"-?\d+\.\d+|-?\d+", m.group(2))]).reshape(-1, 2)
        yield m.group(1), nums, m.group(3)


def test_svg_is_a4_in_millimetres_with_a_100_mm_ruler():
    svg = patterns.circle_grid_sheet().to_svg()
    assert 'width="210mm" height="297mm" viewBox="0 0 210 297"' in svg
    ruler = [pts for tag, pts, _ in _svg_paths(svg) if tag == "ruler"]
    assert len(ruler) == 1
    assert ruler[0][1, 0] - ruler[0][0, 0] == pytest.approx(patterns.RULER_LENGTH)
    assert "Print at 100 %" in svg


def test_robot_marker_is_printed_at_its_design_diameter():
    sheet = patterns.robot_marker_sheets(ids=[7])[0]
    svg = sheet.to_svg()
    filled = [(pts, fill) for tag, pts, fill in _svg_paths(svg) if fill not in ("none",)]
    # The first filled polygon of the marker is its white card, the next its black disc.
    shapes = markers.robot_marker_shapes(7)
    card = filled[0][0]
    assert np.ptp(card[:, 0]) == pytest.approx(markers.ROBOT_MARKER_DIAMETER * 1000, abs=0.01)
    disc = filled[1][0]
    assert np.ptp(disc[:, 1]) == pytest.approx(2 * markers.ROBOT_GEOMETRY.black_outer * 1000, abs=0.01)
    assert filled[1][1] == "#000000" and filled[0][1] == "#ffffff"
    assert len(filled) >= len(shapes)
    assert "robot ID 7" in svg


@pytest.mark.parametrize("marker_id", [2, 57])
def test_marker_forward_points_up_the_page(marker_id):
    """Bit k of each code ring lies at angle (k + 0.5) sectors counter-clockwise from the arrow (up)."""
    sheet = patterns.robot_marker_sheets(ids=[marker_id])[0]
    png = cv2.imdecode(np.frombuffer(sheet.to_png(300), np.uint8), cv2.IMREAD_GRAYSCALE)
    card = sheet.polygons[0][0]
    cx, cy = card[:, 0].mean(), card[:, 1].mean()
    g = markers.ROBOT_GEOMETRY
    angles = (np.arange(markers.CODE_BITS) + 0.5) * 2 * np.pi / markers.CODE_BITS
    for ring, r in enumerate((500 * (g.code_inner + g.code_split), 500 * (g.code_split + g.code_outer))):
        # Forward is page up (-y); counter-clockwise seen on the page turns towards page left (-x).
        x = cx - r * np.sin(angles)
        y = cy - r * np.cos(angles)
        px = png[np.round(y * 300 / 25.4 - 0.5).astype(int), np.round(x * 300 / 25.4 - 0.5).astype(int)]
        np.testing.assert_array_equal(px > 128, markers.robot_marker_code(marker_id)[ring])


def test_pdf_pages_are_a4_at_true_scale():
    pages = patterns.landmark_sheets()
    pdf = pdf_document(pages)
    assert pdf.startswith(b"%PDF-1.4")
    boxes = re.findall(rb"/MediaBox \[0 0 ([\d.]+) ([\d.]+)\]", pdf)
    assert len(boxes) == len(pages)
    for w, h in boxes:
        assert float(w) == pytest.approx(210 * 72 / 25.4, abs=0.01)
        assert float(h) == pytest.approx(297 * 72 / 25.4, abs=0.01)
    text = pdf.decode("latin-1")
    assert f"{PT_PER_MM:.6f} 0 0 {-PT_PER_MM:.6f}" in text  # millimetre user space
    ruler = re.search(r"% ruler\n[\d.]+ G [\d.]+ w ([\d.]+) ([\d.]+) m ([\d.]+) ([\d.]+) l S", text)
    assert float(ruler.group(3)) - float(ruler.group(1)) == pytest.approx(patterns.RULER_LENGTH)
    # The xref table points at each object.
    start = int(re.search(rb"startxref\n(\d+)", pdf).group(1))
    assert pdf[start:start + 4] == b"xref"
    offsets = [int(v) for v in re.findall(rb"(\d{10}) 00000 n", pdf)]
    for k, off in enumerate(offsets, start=1):
        assert pdf[off:off + len(f"{k} 0 obj")].decode() == f"{k} 0 obj"


def test_png_has_300_dpi_and_true_pixel_scale():
    png = patterns.circle_grid_sheet().to_png(300)
    assert png[12:16] == b"IHDR" and png[37:41] == b"pHYs"
    ppm = int.from_bytes(png[41:45], "big")
    assert ppm == round(300 / 0.0254)
    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_GRAYSCALE)
    assert image.shape == (3508, 2480)


def test_circle_grid_is_detected_by_opencv_with_its_printed_spacing():
    png = patterns.circle_grid_sheet().to_png(150)
    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_GRAYSCALE)
    found, centres = cv2.findCirclesGrid(image, patterns.CIRCLE_GRID_SIZE, flags=cv2.CALIB_CB_ASYMMETRIC_GRID)
    assert found
    centres = centres.reshape(-1, 2)
    pts = patterns.circle_grid_points()
    # Pairwise distances in the image match the object points at 150 dpi.
    d_img = np.linalg.norm(centres[0] - centres[-1])
    d_obj = np.linalg.norm(pts[0, :2] - pts[-1, :2]) * 150 / 25.4
    assert d_img == pytest.approx(d_obj, rel=0.002)


def test_committed_sheets_are_up_to_date(tmp_path):
    """patterns/ holds what `testbed patterns` writes now (regenerate with `testbed patterns`)."""
    written = patterns.write_patterns(tmp_path)
    names = sorted(p.name for p in written)
    committed = sorted(p.name for p in (ROOT / "patterns").iterdir() if p.suffix in (".svg", ".pdf"))
    assert names == committed
    for p in written:
        assert p.read_bytes() == (ROOT / "patterns" / p.name).read_bytes(), f"patterns/{p.name} is stale"
