"""The blank page the feeder prints to load a sheet: one empty US letter page as PDF, PWG raster or URF.

A printer takes the formats it lists in ``document-format-supported``: PDF on most IPP
Everywhere printers, PWG raster (``image/pwg-raster``, PWG 5102.4) or Apple raster
(``image/urf``) on those that take only raster, as CUPS's ``ippeveprinter`` does.
:func:`blank_document` makes the page in the format the feeder picked at ``open()``
(:class:`~cell.drivers.ipp_feeder.IppFeeder`), shaped to the raster the printer says it takes:
its lowest resolution, and a grey (or one-bit) page where it takes one.
The page prints nothing; the printer only feeds the sheet.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable
from typing import Any

PDF, PWG_RASTER, URF = "application/pdf", "image/pwg-raster", "image/urf"
DOCUMENT_FORMATS = (PDF, PWG_RASTER, URF)  #: the blank page's formats, in order of preference

LETTER_PT = (612, 792)  #: US letter (8.5 x 11 in), the airplane's stock, in points
LETTER_IN = (8.5, 11.0)
LETTER_PWG_NAME = "na_letter_8.5x11in"


def blank_pdf(size_pt: tuple[int, int] = LETTER_PT) -> bytes:
    """A one-page PDF 1.4 whose page is empty (``size_pt`` points), with an exact cross-reference table."""
    objects = [
        b"<< /Type /Catalog /Pages 2 0 R >>",
        b"<< /Type /Pages /Kids [3 0 R] /Count 1 >>",
        b"<< /Type /Page /Parent 2 0 R /MediaBox [0 0 %d %d] /Resources << >> /Contents 4 0 R >>" % size_pt,
        b"<< /Length 0 >>\nstream\n\nendstream",
    ]
    out = bytearray(b"%PDF-1.4\n%\xe2\xe3\xcf\xd3\n")  # the second line marks the file as binary
    offsets = []
    for number, body in enumerate(objects, start=1):
        offsets.append(len(out))
        out += b"%d 0 obj\n%s\nendobj\n" % (number, body)
    xref = len(out)
    out += b"xref\n0 %d\n0000000000 65535 f \n" % (len(objects) + 1)
    out += b"".join(b"%010d 00000 n \n" % offset for offset in offsets)
    out += b"trailer\n<< /Size %d /Root 1 0 R >>\nstartxref\n%d\n%%%%EOF\n" % (len(objects) + 1, xref)
    return bytes(out)


def _packbits_line(pixel: bytes, count: int) -> bytes:
    """One raster line of ``count`` copies of ``pixel``, in the PWG/URF run encoding (runs of <= 128)."""
    out = bytearray()
    while count > 0:
        run = min(count, 128)
        out += bytes([run - 1]) + pixel
        count -= run
    return bytes(out)


def _blank_lines(pixel: bytes, width: int, height: int) -> bytes:
    """``height`` identical blank lines: each group is a line-repeat byte (n + 1 lines) and one line."""
    line = _packbits_line(pixel, width)
    out = bytearray()
    while height > 0:
        repeat = min(height, 256)
        out += bytes([repeat - 1]) + line
        height -= repeat
    return bytes(out)


# PWG raster colour spaces (PWG 5102.4 / CUPS cups_cspace_t) and their white pixel
_PWG_TYPES = {
    "sgray_8": (18, 8, 1, b"\xff"),  # (cupsColorSpace, bits per pixel, colours, white pixel unit)
    "srgb_8": (19, 24, 3, b"\xff\xff\xff"),
    "black_1": (3, 1, 1, b"\x00"),  # 1 bit per pixel, 1 = ink: eight white pixels per byte
}


def blank_pwg_raster(dpi: int, raster_type: str = "sgray_8") -> bytes:
    """A one-page PWG raster (PWG 5102.4, ``RaS2``) of a blank US letter page at ``dpi``."""
    color_space, bits, colors, white = _PWG_TYPES[raster_type]
    width, height = round(LETTER_IN[0] * dpi), round(LETTER_IN[1] * dpi)
    bytes_per_line = math.ceil(width * bits / 8)
    header = bytearray(1796)
    header[0:9] = b"PwgRaster"  # MediaClass: required
    header[192:201] = b"Automatic"  # OutputType (print-content-optimize)
    ints = {
        276: dpi,  # HWResolution
        280: dpi,
        352: LETTER_PT[0],  # PageSize, points
        356: LETTER_PT[1],
        372: width,  # cupsWidth
        376: height,  # cupsHeight
        384: bits // colors,  # cupsBitsPerColor
        388: bits,  # cupsBitsPerPixel
        392: bytes_per_line,  # cupsBytesPerLine
        396: 0,  # cupsColorOrder: chunky
        400: color_space,  # cupsColorSpace
        420: colors,  # cupsNumColors
        452: 1,  # cupsInteger[0]: TotalPageCount
        456: 1,  # cupsInteger[1]: CrossFeedTransform
        460: 1,  # cupsInteger[2]: FeedTransform
        472: width,  # cupsInteger[5]: ImageBoxRight
        476: height,  # cupsInteger[6]: ImageBoxBottom
        480: 0xFFFFFF,  # cupsInteger[7]: AlternatePrimary (white)
    }
    for offset, value in ints.items():
        struct.pack_into(">I", header, offset, value)
    name = LETTER_PWG_NAME.encode("ascii")
    header[1732 : 1732 + len(name)] = name  # cupsPageSizeName
    unit_count = bytes_per_line if bits < 8 else width  # below 8 bits a run repeats whole bytes
    return b"RaS2" + bytes(header) + _blank_lines(white, unit_count, height)


def blank_urf(dpi: int, color: bool = False) -> bytes:
    """A one-page Apple raster (``image/urf``, ``UNIRAST``) of a blank US letter page at ``dpi``.

    Header of each page (32 bytes, big-endian): bits per pixel, colour space (0 sGray, 1 sRGB),
    duplex (1 one-sided), quality (4 normal), media type, input slot, reserved, then width,
    height and resolution as 32-bit integers.
    """
    width, height = round(LETTER_IN[0] * dpi), round(LETTER_IN[1] * dpi)
    bits, space, white = (24, 1, b"\xff\xff\xff") if color else (8, 0, b"\xff")
    page = struct.pack(">BBBBBBxxxxxxIIIxxxxxxxx", bits, space, 1, 4, 0, 0, width, height, dpi)
    return b"UNIRAST\x00" + struct.pack(">I", 1) + page + _blank_lines(white, width, height)


def _lowest_dpi(resolutions: Iterable[Any], default: int = 300) -> int:
    """The lowest square resolution in dpi of ``pwg-raster-document-resolution-supported`` values."""
    dpis = []
    for value in resolutions:
        if isinstance(value, tuple) and len(value) == 3:
            x, y, units = value
            if x == y and x > 0:
                dpis.append(x if units == 3 else round(x * 2.54))
    return min(dpis, default=default)


def _urf_dpi(urf_supported: Iterable[Any], default: int = 300) -> int:
    """The lowest resolution of ``urf-supported``'s ``RS`` keyword (``RS300-600`` -> 300)."""
    for keyword in urf_supported:
        if isinstance(keyword, str) and keyword.startswith("RS"):
            values = [int(v) for v in keyword[2:].split("-") if v.isdigit()]
            if values:
                return min(values)
    return default


def blank_document(document_format: str, printer: dict[str, list[Any]] | None = None) -> tuple[bytes, str]:
    """The blank page in ``document_format``, shaped to the printer's raster capabilities; and a note."""
    printer = printer or {}
    if document_format == PDF:
        return blank_pdf(), "PDF"
    if document_format == PWG_RASTER:
        types = [t for t in printer.get("pwg-raster-document-type-supported", []) if t in _PWG_TYPES]
        kind = next((t for t in ("sgray_8", "black_1", "srgb_8") if t in types), "sgray_8")
        dpi = _lowest_dpi(printer.get("pwg-raster-document-resolution-supported", []))
        return blank_pwg_raster(dpi, kind), f"PWG raster {kind} {dpi} dpi"
    if document_format == URF:
        urf = [k for k in printer.get("urf-supported", []) if isinstance(k, str)]
        color = not any(k.startswith("W8") for k in urf) and any(k.startswith("SRGB24") for k in urf)
        dpi = _urf_dpi(urf)
        return blank_urf(dpi, color), f"URF {'SRGB24' if color else 'W8'} {dpi} dpi"
    raise ValueError(f"no blank page in {document_format!r}; known: {', '.join(DOCUMENT_FORMATS)}")
