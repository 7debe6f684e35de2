"""A printable page at true scale, written as SVG, PDF or a 300-dpi PNG.

Coordinates are millimetres from the page's top-left corner, y down (as on paper and in SVG).
The writers are small and deterministic (no dates, no random IDs), so the committed sheets
change only when the drawing does.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field

import numpy as np

MM_PER_INCH = 25.4
PT_PER_MM = 72.0 / MM_PER_INCH

#: A4 portrait (mm).
A4 = (210.0, 297.0)


@dataclass
class Sheet:
    """One page: filled polygons, straight strokes and text, in drawing order."""

    width: float = A4[0]
    height: float = A4[1]
    polygons: list = field(default_factory=list)  # (points (K,2) mm, grey 0 black .. 1 white)
    lines: list = field(default_factory=list)  # (points (K,2) mm, width mm, grey, closed, tag)
    texts: list = field(default_factory=list)  # (x, y baseline, text, size mm, anchor)
    _order: list = field(default_factory=list)

    def polygon(self, points: np.ndarray, grey: float) -> None:
        self.polygons.append((np.asarray(points, dtype=float), float(grey)))
        self._order.append(("p", len(self.polygons) - 1))

    def line(self, x0: float, y0: float, x1: float, y1: float, width: float = 0.2, grey: float = 0.0,
             tag: str = "") -> None:
        """A straight stroke; ``tag`` names it in the SVG (id) and PDF (comment) for checking."""
        self.stroke(np.array([[x0, y0], [x1, y1]]), width, grey, False, tag)

    def stroke(self, points: np.ndarray, width: float = 0.2, grey: float = 0.0, closed: bool = False,
               tag: str = "") -> None:
        self.lines.append((np.asarray(points, dtype=float), float(width), float(grey), bool(closed), tag))
        self._order.append(("l", len(self.lines) - 1))

    def text(self, x: float, y: float, text: str, size: float = 3.5, anchor: str = "start") -> None:
        """Text with its baseline at y; ``anchor`` is start, middle or end; ``size`` is the em height (mm)."""
        self.texts.append((x, y, text, size, anchor))
        self._order.append(("t", len(self.texts) - 1))

    def circle_outline(self, cx: float, cy: float, r: float, width: float = 0.15, grey: float = 0.6,
                       segments: int = 180) -> None:
        a = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
        self.stroke(np.column_stack([cx + r * np.cos(a), cy + r * np.sin(a)]), width, grey, closed=True)

    # ------------------------------------------------------------------ SVG
    def to_svg(self) -> str:
        out = [
            '<?xml version="1.0" encoding="UTF-8"?>',
            f'<svg xmlns="http://www.w3.org/2000/svg" width="{self.width:g}mm" height="{self.height:g}mm" '
            f'viewBox="0 0 {self.width:g} {self.height:g}">',
            f'<rect x="0" y="0" width="{self.width:g}" height="{self.height:g}" fill="#ffffff"/>',
        ]
        for kind, i in self._order:
            if kind == "p":
                pts, grey = self.polygons[i]
                d = "M" + " L".join(f"{x:.3f} {y:.3f}" for x, y in pts) + " Z"
                out.append(f'<path d="{d}" fill="{_hex(grey)}"/>')
            elif kind == "l":
                pts, w, grey, closed, tag = self.lines[i]
                d = "M" + " L".join(f"{x:.3f} {y:.3f}" for x, y in pts) + (" Z" if closed else "")
                ident = f' id="{tag}"' if tag else ""
                out.append(f'<path{ident} d="{d}" fill="none" stroke="{_hex(grey)}" stroke-width="{w:g}"/>')
            else:
                x, y, text, size, anchor = self.texts[i]
                out.append(f'<text x="{x:.3f}" y="{y:.3f}" font-family="Helvetica, Arial, sans-serif" '
                           f'font-size="{size:g}" text-anchor="{anchor}">{_xml(text)}</text>')
        out.append("</svg>")
        return "\n".join(out) + "\n"

    # ------------------------------------------------------------------ PDF
    def pdf_content(self) -> bytes:
        """The page's PDF content stream (millimetre user space, y down)."""
        ops = [f"{PT_PER_MM:.6f} 0 0 {-PT_PER_MM:.6f} 0 {self.height * PT_PER_MM:.4f} cm"]
        for kind, i in self._order:
            if kind == "p":
                pts, grey = self.polygons[i]
                path = [f"{pts[0, 0]:.3f} {pts[0, 1]:.3f} m"] + [f"{x:.3f} {y:.3f} l" for x, y in pts[1:]]
                ops.append(f"{grey:.4f} g " + " ".join(path) + " h f")
            elif kind == "l":
                pts, w, grey, closed, tag = self.lines[i]
                path = [f"{pts[0, 0]:.3f} {pts[0, 1]:.3f} m"] + [f"{x:.3f} {y:.3f} l" for x, y in pts[1:]]
                if tag:
                    ops.append(f"% {tag}")
                ops.append(f"{grey:.4f} G {w:.4f} w " + " ".join(path) + (" h S" if closed else " S"))
            else:
                x, y, text, size, anchor = self.texts[i]
                width = _helvetica_width(text) * size
                dx = {"start": 0.0, "middle": -width / 2, "end": -width}[anchor]
                ops.append(f"BT /F1 1 Tf 0 g {size:.4f} 0 0 {-size:.4f} {x + dx:.4f} {y:.4f} Tm "
                           f"({_pdf_string(text)}) Tj ET")
        return ("\n".join(ops) + "\n").encode("latin-1")

    # ------------------------------------------------------------------ PNG
    def to_png(self, dpi: int = 300) -> bytes:
        """The page rasterised at ``dpi`` (grey, anti-aliased), with its resolution stored in the file."""
        import cv2

        scale = dpi / MM_PER_INCH
        w = int(round(self.width * scale))
        h = int(round(self.height * scale))
        image = np.full((h, w), 255, dtype=np.uint8)
        shift = 4
        for kind, i in self._order:
            if kind == "p":
                pts, grey = self.polygons[i]
                # Pixel centre j sits at (j + 0.5) / scale mm.
                px = np.round((pts * scale - 0.5) * (1 << shift)).astype(np.int32)
                cv2.fillPoly(image, [px], int(round(255 * grey)), lineType=cv2.LINE_AA, shift=shift)
            elif kind == "l":
                pts, lw, grey, closed, _ = self.lines[i]
                px = np.round((pts * scale - 0.5) * (1 << shift)).astype(np.int32)
                cv2.polylines(image, [px], closed, int(round(255 * grey)), max(1, int(round(lw * scale))),
                              lineType=cv2.LINE_AA, shift=shift)
            else:
                x, y, text, size, anchor = self.texts[i]
                font = cv2.FONT_HERSHEY_SIMPLEX
                font_scale = size * scale / 30.0
                thickness = max(1, int(round(font_scale * 2)))
                (tw, _), _ = cv2.getTextSize(text, font, font_scale, thickness)
                dx = {"start": 0, "middle": -tw // 2, "end": -tw}[anchor]
                cv2.putText(image, text, (int(round(x * scale)) + dx, int(round(y * scale))), font, font_scale,
                            0, thickness, cv2.LINE_AA)
        ok, data = cv2.imencode(".png", image)
        if not ok:  # pragma: no cover
            raise RuntimeError("PNG encoding failed")
        return _png_with_dpi(bytes(data), dpi)


def pdf_document(pages: list[Sheet]) -> bytes:
    """A PDF file with one page per sheet (Helvetica for text, no compression, no dates)."""
    objects: list[bytes] = []

    def add(body: bytes) -> int:
        objects.append(body)
        return len(objects)

    catalog = add(b"")  # filled in below
    pages_id = add(b"")
    font = add(b"<< /Type /Font /Subtype /Type1 /BaseFont /Helvetica /Encoding /WinAnsiEncoding >>")
    page_ids = []
    for sheet in pages:
        content = sheet.pdf_content()
        stream = add(b"<< /Length %d >>\nstream\n" % len(content) + content + b"endstream")
        media = f"[0 0 {sheet.width * PT_PER_MM:.3f} {sheet.height * PT_PER_MM:.3f}]".encode()
        page_ids.append(add(b"<< /Type /Page /Parent %d 0 R /MediaBox " % pages_id + media
                            + b" /Resources << /Font << /F1 %d 0 R >> >> /Contents %d 0 R >>" % (font, stream)))
    objects[catalog - 1] = b"<< /Type /Catalog /Pages %d 0 R >>" % pages_id
    kids = b" ".join(b"%d 0 R" % p for p in page_ids)
    objects[pages_id - 1] = b"<< /Type /Pages /Kids [" + kids + b"] /Count %d >>" % len(page_ids)
    out = bytearray(b"%PDF-1.4\n%\xe2\xe3\xcf\xd3\n")
    offsets = []
    for k, body in enumerate(objects, start=1):
        offsets.append(len(out))
        out += b"%d 0 obj\n" % k + body + b"\nendobj\n"
    xref = len(out)
    out += b"xref\n0 %d\n0000000000 65535 f \n" % (len(objects) + 1)
    for off in offsets:
        out += b"%010d 00000 n \n" % off
    out += b"trailer\n<< /Size %d /Root %d 0 R >>\nstartxref\n%d\n%%%%EOF\n" % (len(objects) + 1, catalog, xref)
    return bytes(out)


def _hex(grey: float) -> str:
    g = int(round(255 * min(1.0, max(0.0, grey))))
    return f"#{g:02x}{g:02x}{g:02x}"


def _xml(text: str) -> str:
    return text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def _pdf_string(text: str) -> str:
    return text.replace("\\", "\\\\").replace("(", "\\(").replace(")", "\\)")


# Helvetica advance widths (1/1000 em) of printable ASCII 32..126.
_HELVETICA = [
    278, 278, 355, 556, 556, 889, 667, 191, 333, 333, 389, 584, 278, 333, 278, 278, 556, 556, 556, 556,
    556, 556, 556, 556, 556, 556, 278, 278, 584, 584, 584, 556, 1015, 667, 667, 722, 722, 667, 611, 778,
    722, 278, 500, 667, 556, 833, 722, 778, 667, 778, 722, 667, 611, 722, 667, 944, 667, 667, 611, 278,
    278, 278, 469, 556, 333, 556, 556, 500, 556, 556, 278, 556, 556, 222, 222, 500, 222, 833, 556, 556,
    556, 556, 333, 500, 278, 556, 500, 722, 500, 500, 500, 334, 260, 334, 584,
]


def _helvetica_width(text: str) -> float:
    """Width of ``text`` in em (for centring text in the PDF)."""
    return sum(_HELVETICA[ord(c) - 32] if 32 <= ord(c) <= 126 else 556 for c in text) / 1000.0


def _png_with_dpi(png: bytes, dpi: int) -> bytes:
    """Insert a pHYs chunk (pixels per metre) after IHDR so viewers print at true size."""
    ppm = int(round(dpi / 0.0254))
    body = b"pHYs" + struct.pack(">IIB", ppm, ppm, 1)
    chunk = struct.pack(">I", 9) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)
    ihdr_end = 8 + 4 + 4 + 13 + 4
    return png[:ihdr_end] + chunk + png[ihdr_end:]
