"""The paper feeder as the paper built it: a printer that prints one blank page, over IPP.

In PaperBot a cheap inkjet printer loads each sheet by printing a blank page onto the folding
table. Every network printer speaks the Internet Printing Protocol (IPP/1.1, RFC 8011; IPP
Everywhere, PWG 5100.14), so this driver is a small IPP client on the standard library:
``http.client`` for the HTTP POST of ``application/ipp`` and ``struct`` for the binary message
(version, operation-id, request-id, attribute groups of tagged values, end-of-attributes, then
the document).

:class:`IppFeeder` implements :class:`~cell.devices.interfaces.PaperFeeder`:

- ``open()`` asks Get-Printer-Attributes (``printer-state``, ``printer-state-reasons``,
  ``printer-is-accepting-jobs``, ``media-ready``, ``document-format-supported``...) and refuses
  with a :class:`~cell.devices.lifecycle.DeviceOpenError` naming the printer URI and what it
  answered when the printer cannot be reached, is not an IPP printer, or is not accepting jobs.
  It also picks the blank page's format: PDF when the printer takes it, else PWG raster
  (``image/pwg-raster``) or Apple raster (``image/urf``), the two raster formats that IPP
  Everywhere and AirPrint printers (and CUPS's ``ippeveprinter``) accept.
- ``feed_sheet()`` returns a :class:`~cell.devices.handles.CommandHandle` at once. The feeder's
  worker thread checks the printer, sends Print-Job with the one-page blank document and polls
  Get-Job-Attributes (``job-state``, ``job-state-reasons``) every ``poll_s`` until the job is
  completed, canceled or aborted, or ``timeout_s`` has passed. Cancelling the handle (a
  pre-empted skill, the tree's timeout) sends Cancel-Job. A printer may still print a cancelled
  job that was waiting for paper once the tray is refilled, so the next feed first follows that
  job to its end and, if its sheet came out, takes it as its own: the feeder never has two jobs
  at the printer, and a refilled tray does not put a second sheet on the table.

Faults (``DeviceFault.kind``), from ``printer-state-reasons`` and ``job-state-reasons``
(RFC 8011 5.4.12; a reason may carry a ``-report``, ``-warning`` or ``-error`` suffix):

- ``media-jam`` -> ``misfeed``: the sheet jammed; the tree may try another sheet.
- ``media-empty``, ``media-needed`` -> ``paper_out``: the tray is empty; a person must refill it.
- any other stopped printer, aborted or printer-canceled job, refused request, lost connection
  -> ``feeder_error``, with the printer's own reasons and message.
- a job not done ``timeout_s`` after it was sent -> ``feeder_timeout`` (the job is cancelled).

Before the job is sent and while it waits or prints, a reason that stops the feed fails it at
once (and cancels the job): ``media-jam`` or ``media-needed`` (the printer waits for paper) with
any suffix but ``-report``, ``media-empty`` without suffix or with ``-error`` (a
``media-empty-warning`` may be another tray), or a stopped printer. A printer that answers
Print-Job with ``server-error-busy`` (another job is printing) is asked again each ``poll_s``
until ``timeout_s``. Once the job has ended badly, every reason counts, whatever its suffix: a
printer that is idle again reports its jam as ``media-jam-report``.

In a partly simulated cell the sheet also has to appear in the simulated world: the cell gives
an ``on_sheet_fed`` callback, which the handle calls from the polling (tick) thread when the
printer reports the job completed; it may raise a :class:`~cell.devices.handles.DeviceFault`.

TLS: an ``ipps://`` URI is HTTPS with the system's certificate check; printers with a
self-signed certificate need ``ipp://`` (or their certificate in the system store).
"""

from __future__ import annotations

import http.client
import logging
import math
import ssl
import struct
import threading
import time
import urllib.parse
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

from cell.devices.handles import CommandHandle, DeviceFault, failed_handle
from cell.devices.lifecycle import DeviceOpenError

log = logging.getLogger(__name__)

IPP_PORT = 631
REQUEST_TIMEOUT_S = 10.0  #: one HTTP request's socket timeout (connect, send, receive)
USER_NAME = "paperbot"
JOB_NAME = "paperbot blank sheet"

# -- the IPP message: operations, status codes, tags (RFC 8010 3.5, RFC 8011 4.1) ------------------

PRINT_JOB = 0x0002
CANCEL_JOB = 0x0008
GET_JOB_ATTRIBUTES = 0x0009
GET_PRINTER_ATTRIBUTES = 0x000B

OPERATION_TAG, JOB_TAG, END_TAG, PRINTER_TAG, UNSUPPORTED_TAG = 0x01, 0x02, 0x03, 0x04, 0x05
UNSUPPORTED_VALUE, UNKNOWN_VALUE, NO_VALUE = 0x10, 0x12, 0x13
INTEGER, BOOLEAN, ENUM = 0x21, 0x22, 0x23
OCTET_STRING, DATE_TIME, RESOLUTION, RANGE_OF_INTEGER = 0x30, 0x31, 0x32, 0x33
BEGIN_COLLECTION, TEXT_WITH_LANGUAGE, NAME_WITH_LANGUAGE, END_COLLECTION = 0x34, 0x35, 0x36, 0x37
TEXT, NAME, KEYWORD, URI, URI_SCHEME = 0x41, 0x42, 0x44, 0x45, 0x46
CHARSET, LANGUAGE, MIME_TYPE, MEMBER_NAME = 0x47, 0x48, 0x49, 0x4A
_STRING_TAGS = frozenset({OCTET_STRING, TEXT, NAME, KEYWORD, URI, URI_SCHEME, CHARSET, LANGUAGE, MIME_TYPE})
_STRING_TAGS |= {MEMBER_NAME, 0x40, 0x43}  # 0x40, 0x43: reserved string tags, read as text

STATUS_NAMES = {
    0x0000: "successful-ok",
    0x0001: "successful-ok-ignored-or-substituted-attributes",
    0x0002: "successful-ok-conflicting-attributes",
    0x0400: "client-error-bad-request",
    0x0401: "client-error-forbidden",
    0x0402: "client-error-not-authenticated",
    0x0403: "client-error-not-authorized",
    0x0404: "client-error-not-possible",
    0x0405: "client-error-timeout",
    0x0406: "client-error-not-found",
    0x0407: "client-error-gone",
    0x0408: "client-error-request-entity-too-large",
    0x040A: "client-error-document-format-not-supported",
    0x040B: "client-error-attributes-or-values-not-supported",
    0x040C: "client-error-uri-scheme-not-supported",
    0x040D: "client-error-charset-not-supported",
    0x0500: "server-error-internal-error",
    0x0501: "server-error-operation-not-supported",
    0x0502: "server-error-service-unavailable",
    0x0503: "server-error-version-not-supported",
    0x0504: "server-error-device-error",
    0x0505: "server-error-temporary-error",
    0x0506: "server-error-not-accepting-jobs",
    0x0507: "server-error-busy",
    0x0508: "server-error-job-canceled",
}
PRINTER_STATES = {3: "idle", 4: "processing", 5: "stopped"}
JOB_STATES = {
    3: "pending",
    4: "pending-held",
    5: "processing",
    6: "processing-stopped",
    7: "canceled",
    8: "aborted",
    9: "completed",
}
PRINTER_STOPPED = 5
JOB_PROCESSING, JOB_PROCESSING_STOPPED, JOB_CANCELED, JOB_ABORTED, JOB_COMPLETED = 5, 6, 7, 8, 9

PRINTER_ATTRIBUTES = (
    "printer-state",
    "printer-state-reasons",
    "printer-state-message",
    "printer-is-accepting-jobs",
    "media-ready",
    "document-format-supported",
    "ipp-versions-supported",
    "printer-make-and-model",
    "printer-firmware-string-version",
    "pwg-raster-document-resolution-supported",
    "pwg-raster-document-type-supported",
    "urf-supported",
)  #: what open() asks of the printer
STATUS_ATTRIBUTES = (
    "printer-state",
    "printer-state-reasons",
    "printer-state-message",
    "printer-is-accepting-jobs",
)
JOB_ATTRIBUTES = (
    "job-state",
    "job-state-reasons",
    "job-state-message",
    "job-impressions-completed",
    "job-media-sheets-completed",
)

PDF, PWG_RASTER, URF = "application/pdf", "image/pwg-raster", "image/urf"
DOCUMENT_FORMATS = (PDF, PWG_RASTER, URF)  #: the blank page's formats, in order of preference

# -- faults from the printer's reasons ------------------------------------------------------------

REASON_FAULTS = {"media-jam": "misfeed", "media-empty": "paper_out", "media-needed": "paper_out"}
"""State reasons (without their suffix) that are a fault of their own kind; the first in this
order wins when several are reported (a jam must be cleared before the tray matters)."""

STOPPING_SEVERITIES = {
    "media-jam": ("", "error", "warning"),
    "media-needed": ("", "error", "warning"),  # the printer waits for paper to be loaded
    "media-empty": ("", "error"),  # a -warning may be a tray the job does not use
}
"""The suffixes (without the dash) with which a reason of :data:`REASON_FAULTS` stops a feed."""

RETRY_LATER = frozenset({0x0502, 0x0505, 0x0507})  #: service unavailable, temporary error, busy
NOT_FOUND = 0x0406

_FAULT_ADVICE = {
    "misfeed": "paper jam: the sheet did not come through; clear the printer's paper path",
    "paper_out": "the paper tray is empty: a person must refill the tray before the cell goes on",
}
_SUFFIXES = ("-report", "-warning", "-error")


class IppError(Exception):
    """A request the printer did not answer properly: unreachable, not IPP, or a refused operation."""

    def __init__(self, message: str, status: int | None = None) -> None:
        """``message`` is one line fit for a fault; ``status`` the IPP status code when there was one."""
        super().__init__(message)
        self.status = status


@dataclass
class IppResponse:
    """A decoded IPP response: its status and its attribute groups (tag, {name: [values]})."""

    version: tuple[int, int]
    status: int
    request_id: int
    groups: list[tuple[int, dict[str, list[Any]]]] = field(default_factory=list)

    @property
    def status_name(self) -> str:
        """The status code's keyword (``successful-ok``), or its hex value if unknown."""
        return STATUS_NAMES.get(self.status, f"status 0x{self.status:04x}")

    @property
    def explained(self) -> str:
        """The status keyword and the printer's ``status-message``: ``client-error-not-found (Job not found.)``."""
        message = self.first(OPERATION_TAG, "status-message", "")
        return f"{self.status_name} ({message})" if message else self.status_name

    @property
    def ok(self) -> bool:
        """Whether the operation succeeded (status 0x0000..0x00ff)."""
        return self.status < 0x0100

    def group(self, tag: int) -> dict[str, list[Any]]:
        """All attributes of the groups with ``tag``, merged (empty if there is none)."""
        merged: dict[str, list[Any]] = {}
        for group_tag, attributes in self.groups:
            if group_tag == tag:
                merged.update(attributes)
        return merged

    def first(self, tag: int, name: str, default: Any = None) -> Any:
        """The first value of attribute ``name`` in the ``tag`` groups."""
        values = self.group(tag).get(name)
        return values[0] if values else default


# -- encoding -------------------------------------------------------------------------------------

Attribute = tuple[int, str, Sequence[Any]]
"""One attribute to send: (value tag, name, values)."""


def _encode_value(tag: int, value: Any) -> bytes:
    if tag in (INTEGER, ENUM):
        return struct.pack(">i", int(value))
    if tag == BOOLEAN:
        return b"\x01" if value else b"\x00"
    if tag in (UNSUPPORTED_VALUE, UNKNOWN_VALUE, NO_VALUE):
        return b""
    if isinstance(value, bytes):
        return value
    return str(value).encode("utf-8")


def encode_request(
    operation: int,
    request_id: int,
    groups: Sequence[tuple[int, Sequence[Attribute]]],
    document: bytes = b"",
    version: tuple[int, int] = (1, 1),
) -> bytes:
    """One IPP request message (RFC 8010 3.1): header, attribute groups, end tag, then ``document``."""
    out = bytearray(struct.pack(">bbhi", version[0], version[1], operation, request_id))
    for group_tag, attributes in groups:
        out.append(group_tag)
        for tag, name, values in attributes:
            for index, value in enumerate(values):
                name_bytes = name.encode("ascii") if index == 0 else b""
                data = _encode_value(tag, value)
                out += struct.pack(">bh", tag, len(name_bytes)) + name_bytes
                out += struct.pack(">h", len(data)) + data
    out.append(END_TAG)
    return bytes(out) + document


def operation_attributes(printer_uri: str, *extra: Attribute) -> tuple[int, list[Attribute]]:
    """The operation group every request starts with (charset, language, printer-uri), then ``extra``."""
    return (
        OPERATION_TAG,
        [
            (CHARSET, "attributes-charset", ["utf-8"]),
            (LANGUAGE, "attributes-natural-language", ["en"]),
            (URI, "printer-uri", [printer_uri]),
            *extra,
        ],
    )


# -- decoding -------------------------------------------------------------------------------------


class _Reader:
    """A cursor over an IPP message; a short message is an :class:`IppError`, never an IndexError."""

    def __init__(self, data: bytes) -> None:
        self.data = data
        self.pos = 0

    def take(self, n: int) -> bytes:
        if self.pos + n > len(self.data):
            raise IppError(f"the printer's IPP answer is cut short at byte {self.pos} of {len(self.data)}")
        chunk = self.data[self.pos : self.pos + n]
        self.pos += n
        return chunk

    def u8(self) -> int:
        return self.take(1)[0]

    def u16(self) -> int:
        return int(struct.unpack(">H", self.take(2))[0])

    def peek(self) -> int:
        if self.pos >= len(self.data):
            raise IppError("the printer's IPP answer has no end-of-attributes tag")
        return self.data[self.pos]

    def value(self) -> tuple[int, str, bytes]:
        """One attribute-with-one-value (or additional value): value tag, name, raw value."""
        tag = self.u8()
        name = self.take(self.u16()).decode("utf-8", errors="replace")
        return tag, name, self.take(self.u16())


def _decode_value(tag: int, raw: bytes) -> Any:
    if tag in (INTEGER, ENUM) and len(raw) == 4:
        return struct.unpack(">i", raw)[0]
    if tag == BOOLEAN and len(raw) == 1:
        return raw != b"\x00"
    if tag == RESOLUTION and len(raw) == 9:
        return struct.unpack(">iib", raw)  # (cross-feed, feed, units: 3 = dpi, 4 = dots per cm)
    if tag == RANGE_OF_INTEGER and len(raw) == 8:
        return struct.unpack(">ii", raw)
    if tag in (TEXT_WITH_LANGUAGE, NAME_WITH_LANGUAGE) and len(raw) >= 4:
        n = struct.unpack(">H", raw[:2])[0]
        m = struct.unpack(">H", raw[2 + n : 4 + n])[0] if len(raw) >= 4 + n else 0
        return raw[4 + n : 4 + n + m].decode("utf-8", errors="replace")
    if tag in (UNSUPPORTED_VALUE, UNKNOWN_VALUE, NO_VALUE):
        return None
    if tag in _STRING_TAGS:
        return raw.decode("utf-8", errors="replace")
    return raw  # dateTime, octets of unknown tags: kept as bytes


def _read_collection(reader: _Reader) -> dict[str, list[Any]]:
    """The members of a collection value, up to its endCollection (RFC 8010 3.1.6)."""
    members: dict[str, list[Any]] = {}
    member: str | None = None
    while True:
        tag, _name, raw = reader.value()
        if tag == END_COLLECTION:
            return members
        if tag == MEMBER_NAME:
            member = raw.decode("utf-8", errors="replace")
            members[member] = []
            continue
        value = _read_collection(reader) if tag == BEGIN_COLLECTION else _decode_value(tag, raw)
        if member is None:
            raise IppError("the printer's IPP answer has a collection value without a member name")
        members[member].append(value)


def decode_response(data: bytes) -> IppResponse:
    """Parse an IPP response message; raises :class:`IppError` if it is not one."""
    reader = _Reader(data)
    major, minor = reader.u8(), reader.u8()
    status = reader.u16()
    request_id = int(struct.unpack(">i", reader.take(4))[0])
    if major not in (1, 2):
        raise IppError(f"not an IPP answer (version {major}.{minor})")
    response = IppResponse((major, minor), status, request_id)
    attributes: dict[str, list[Any]] | None = None
    last: list[Any] | None = None
    while True:
        tag = reader.peek()
        if tag == END_TAG:
            break
        if tag < 0x10:  # a delimiter: a new attribute group begins
            reader.u8()
            attributes, last = {}, None
            response.groups.append((tag, attributes))
            continue
        tag, name, raw = reader.value()
        if attributes is None:
            raise IppError("the printer's IPP answer has an attribute before any group")
        value = _read_collection(reader) if tag == BEGIN_COLLECTION else _decode_value(tag, raw)
        if name:
            last = attributes[name] = [value]
        elif last is not None:
            last.append(value)  # an additional value of the attribute before
        else:
            raise IppError("the printer's IPP answer has an additional value without an attribute")
    return response


# -- the printer URI and the transport --------------------------------------------------------------


def split_printer_uri(uri: str) -> tuple[str, str, int, str]:
    """``ipp://host[:port]/path`` -> (scheme, host, port, path); raises ValueError naming what is wrong.

    ``ipp`` and ``ipps`` both default to port 631 (RFC 7472); the path is required
    (``/ipp/print`` on IPP Everywhere printers).
    """
    parts = urllib.parse.urlsplit(uri)
    if parts.scheme not in ("ipp", "ipps"):
        raise ValueError(f"{uri!r} is not an ipp:// or ipps:// printer URI")
    try:
        host, port = parts.hostname, parts.port
    except ValueError as exc:  # a port that is not a number, or out of range
        raise ValueError(f"{uri!r}: {exc}") from None
    if not host:
        raise ValueError(f"{uri!r} names no printer host")
    if not parts.path or parts.path == "/":
        raise ValueError(f"{uri!r} names no printer path (IPP Everywhere printers use /ipp/print)")
    if parts.query or parts.fragment:
        raise ValueError(f"{uri!r}: a printer URI has no query or fragment")
    return parts.scheme, host, port or IPP_PORT, parts.path


class IppClient:
    """Requests to one printer: each one an HTTP POST of ``application/ipp`` on a fresh connection.

    A fresh connection per request costs a TCP handshake a second; it saves reasoning about
    printers that close idle connections (most do, after a few seconds).
    """

    def __init__(self, uri: str, timeout_s: float = REQUEST_TIMEOUT_S) -> None:
        """A client of the printer at ``uri`` (``ipp://`` or ``ipps://``)."""
        self.uri = uri
        self.scheme, self.host, self.port, self.path = split_printer_uri(uri)
        self.timeout_s = timeout_s
        self.version: tuple[int, int] = (1, 1)
        self._request_id = 0
        self._lock = threading.Lock()

    def _next_id(self) -> int:
        with self._lock:
            self._request_id += 1
            return self._request_id

    def request(
        self,
        operation: int,
        groups: Sequence[tuple[int, Sequence[Attribute]]],
        document: bytes = b"",
    ) -> IppResponse:
        """Send one request and decode the answer; any failure is an :class:`IppError` with one line."""
        request_id = self._next_id()
        body = encode_request(operation, request_id, groups, document, self.version)
        connection: http.client.HTTPConnection
        if self.scheme == "ipps":
            connection = http.client.HTTPSConnection(
                self.host, self.port, timeout=self.timeout_s, context=ssl.create_default_context()
            )
        else:
            connection = http.client.HTTPConnection(self.host, self.port, timeout=self.timeout_s)
        try:
            connection.request(
                "POST", self.path, body, {"Content-Type": "application/ipp", "Accept": "application/ipp"}
            )
            answer = connection.getresponse()
            data = answer.read()
        except TimeoutError:
            raise IppError(f"no answer within {self.timeout_s:g} s") from None
        except ssl.SSLError as exc:
            raise IppError(f"TLS failed: {exc.reason or exc}") from None
        except OSError as exc:
            raise IppError((exc.strerror or str(exc) or type(exc).__name__).lower()) from None
        except http.client.HTTPException as exc:
            raise IppError(f"not an HTTP answer ({type(exc).__name__}: {exc})") from None
        finally:
            connection.close()
        if answer.status != 200:
            raise IppError(f"HTTP {answer.status} {answer.reason} for POST {self.path}")
        content_type = answer.getheader("Content-Type", "")
        if not content_type.startswith("application/ipp"):
            raise IppError(f"not an IPP printer (it answered {content_type or 'no content type'})")
        response = decode_response(data)
        if response.request_id != request_id:
            raise IppError(f"answer to request {response.request_id}, not to request {request_id}")
        return response

    def get_printer_attributes(self, names: Iterable[str]) -> IppResponse:
        """Get-Printer-Attributes for ``names``; a refused request is an :class:`IppError`."""
        response = self.request(
            GET_PRINTER_ATTRIBUTES,
            [operation_attributes(self.uri, (KEYWORD, "requested-attributes", list(names)))],
        )
        if not response.ok:
            raise IppError(f"Get-Printer-Attributes: {response.explained}", response.status)
        return response


# -- the blank page -------------------------------------------------------------------------------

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


# -- faults ---------------------------------------------------------------------------------------


def split_reason(reason: str) -> tuple[str, str]:
    """``media-jam-error`` -> (``media-jam``, ``error``); a reason without suffix has severity ``""``."""
    for suffix in _SUFFIXES:
        if reason.endswith(suffix):
            return reason[: -len(suffix)], suffix[1:]
    return reason, ""


def fault_kind_of_reasons(reasons: Iterable[str], stopping_only: bool = False) -> str | None:
    """The fault kind of the first reason in :data:`REASON_FAULTS` among ``reasons``, else None.

    ``stopping_only`` counts only the severities of :data:`STOPPING_SEVERITIES` (a reason that
    stops the feed now), so not ``media-jam-report`` or ``media-empty-warning``.
    """
    found = set()
    for reason in reasons:
        base, severity = split_reason(str(reason))
        if not stopping_only or severity in STOPPING_SEVERITIES.get(base, ()):
            found.add(base)
    return next((kind for reason, kind in REASON_FAULTS.items() if reason in found), None)


def _reasons(values: Iterable[Any] | None) -> list[str]:
    return [str(v) for v in values or () if v and v != "none"]


def _describe_reasons(label: str, values: Iterable[Any] | None) -> str:
    reasons = _reasons(values)
    return f"{label}: {', '.join(reasons)}" if reasons else ""


def _join(*parts: str) -> str:
    return "; ".join(p for p in parts if p)


# -- the device -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class IppFeederSettings:
    """Everything the driver needs of one printer, from its cell file entry."""

    uri: str
    timeout_s: float = 25.0  #: the tree's load_paper_timeout is 30 s: this one reports first
    poll_s: float = 1.0
    document_format: str | None = None  #: None: PDF if the printer takes it, else PWG raster, else URF
    request_timeout_s: float = REQUEST_TIMEOUT_S


class IppFeeder:
    """The paper feeder: an IPP printer printing one blank page per sheet (a :class:`PaperFeeder`)."""

    def __init__(
        self,
        name: str,
        settings: IppFeederSettings,
        on_sheet_fed: Callable[[], None] | None = None,
    ) -> None:
        """Nothing is connected until :meth:`open`; ``on_sheet_fed`` runs when a feed completes."""
        self.name = name
        self.settings = settings
        self.address = f"ipp printer at {settings.uri}"
        self.client = IppClient(settings.uri, settings.request_timeout_s)
        self.on_sheet_fed = on_sheet_fed
        self.document_format = ""
        self.document = b""
        self.document_note = ""
        self.printer: dict[str, list[Any]] = {}  #: what open() read: attribute -> values
        self.sheets_fed = 0
        self.last_job_id: int | None = None
        #: a job this feeder cancelled, whose end the printer has not yet reported
        self.unfinished_job: int | None = None
        self._worker: ThreadPoolExecutor | None = None
        self._current: threading.Event | None = None

    # -- lifecycle --------------------------------------------------------------------------------

    def open(self) -> None:
        """Read the printer's attributes, pick the page format, start the worker; DeviceOpenError if unusable."""
        if self._worker is not None:
            return  # already open
        uri = self.settings.uri
        try:
            response = self.client.get_printer_attributes(PRINTER_ATTRIBUTES)
        except IppError as exc:
            raise DeviceOpenError(self.name, uri, str(exc)) from None
        printer = response.group(PRINTER_TAG)
        self.printer = printer
        versions = [str(v) for v in printer.get("ipp-versions-supported", [])]
        self.client.version = (2, 0) if "2.0" in versions else (1, 1)
        state = printer.get("printer-state", [None])[0]
        if printer.get("printer-is-accepting-jobs", [True])[0] is False:
            said = _join(
                f"printer-state {PRINTER_STATES.get(state, state)}",
                _describe_reasons("printer-state-reasons", printer.get("printer-state-reasons")),
            )
            raise DeviceOpenError(self.name, uri, f"not accepting jobs ({said})")
        if state is None:
            raise DeviceOpenError(self.name, uri, "the printer did not report its printer-state")
        self.document_format = self._pick_format(printer.get("document-format-supported", []))
        self.document, self.document_note = blank_document(self.document_format, printer)
        self._worker = ThreadPoolExecutor(1, thread_name_prefix=f"ipp-{self.name}")
        log.info(
            "%s: %s at %s, %s, blank page as %s",
            self.name,
            printer.get("printer-make-and-model", ["printer"])[0],
            uri,
            PRINTER_STATES.get(state, state),
            self.document_note,
        )

    def _pick_format(self, supported: Sequence[Any]) -> str:
        formats = [str(f) for f in supported]
        wanted = self.settings.document_format
        if wanted is not None:
            if formats and wanted not in formats:  # application/octet-stream: it guesses among the rest
                raise DeviceOpenError(
                    self.name,
                    self.settings.uri,
                    f"does not take {wanted} (document-format-supported: {', '.join(formats)})",
                )
            return wanted
        for candidate in DOCUMENT_FORMATS:
            if candidate in formats:
                return candidate
        if not formats:
            return PDF  # a printer that does not say: PDF is what IPP Everywhere printers take
        raise DeviceOpenError(
            self.name,
            self.settings.uri,
            f"takes none of {', '.join(DOCUMENT_FORMATS)} (document-format-supported: {', '.join(formats)})",
        )

    def close(self) -> None:
        """Cancel a feed in progress (its job too), stop the worker; safe to call twice, never raises."""
        if self._current is not None:
            self._current.set()
        if self._worker is not None:
            self._worker.shutdown(wait=True, cancel_futures=True)
            self._worker = None

    def describe(self) -> dict[str, Any]:
        """What the printer says of itself now, for ``paperbot cell check --connect``."""
        try:
            printer = self.client.get_printer_attributes(PRINTER_ATTRIBUTES).group(PRINTER_TAG)
        except IppError as exc:
            return {"state": None, "error": f"not answering: {exc}"}
        state = printer.get("printer-state", [None])[0]
        reasons = _reasons(printer.get("printer-state-reasons"))
        return {
            "version": printer.get("printer-firmware-string-version", [""])[0],
            "serial_number": "",
            "state": PRINTER_STATES.get(state, state),
            "error": ", ".join(reasons),
            "model": printer.get("printer-make-and-model", [""])[0],
            "media_ready": printer.get("media-ready", []),
            "document_format": self.document_format,
        }

    # -- the command ------------------------------------------------------------------------------

    def feed_sheet(self) -> CommandHandle:
        """Print one blank page; the handle succeeds with True once the printer reports the job completed."""
        description = f"{self.name} feed sheet"
        if self._worker is None:
            return failed_handle(
                description, DeviceFault("not_open", self.name, "the printer is not open (open it first)")
            )
        cancel = threading.Event()
        future: Future[int] | None = None

        def poll(handle: CommandHandle) -> None:
            if future is None or not future.done():
                return
            exc = future.exception()
            if isinstance(exc, DeviceFault):
                handle.fail(exc)
                return
            if exc is not None:
                handle.fail(DeviceFault("feeder_error", self.name, f"{type(exc).__name__}: {exc}"))
                return
            try:
                if self.on_sheet_fed is not None:
                    self.on_sheet_fed()
            except DeviceFault as fault:
                handle.fail(fault)
                return
            self.sheets_fed += 1
            handle.succeed(True)

        handle = CommandHandle(description, poll_hook=poll, cancel_hook=lambda _h: cancel.set())
        future = self._worker.submit(self._feed, handle, cancel)
        return handle

    def _feed(self, handle: CommandHandle, cancel: threading.Event) -> int:
        """The worker's job: check the printer, send the page, follow the job; returns the job id."""
        if cancel.is_set():
            raise DeviceFault("cancelled", self.name, "cancelled before the page was sent")
        self._current = cancel
        try:
            return self._print_and_wait(handle, cancel)
        except IppError as exc:
            raise DeviceFault("feeder_error", self.name, f"printer at {self.settings.uri}: {exc}") from None
        finally:
            if self._current is cancel:
                self._current = None

    def _printer_status(self) -> dict[str, list[Any]]:
        return self.client.get_printer_attributes(STATUS_ATTRIBUTES).group(PRINTER_TAG)

    def _check_printer(self, what: str, job: dict[str, list[Any]] | None = None) -> dict[str, list[Any]]:
        """The printer's status now; a fault if a reason or its state stops the feed."""
        status = self._printer_status()
        kind = fault_kind_of_reasons(status.get("printer-state-reasons", []), stopping_only=True)
        stopped = status.get("printer-state", [None])[0] == PRINTER_STOPPED
        if kind is not None or stopped or status.get("printer-is-accepting-jobs", [True])[0] is False:
            raise self._fault(kind or "feeder_error", what, status, job)
        return status

    def _print_and_wait(self, handle: CommandHandle, cancel: threading.Event) -> int:
        started = time.monotonic()
        deadline = started + self.settings.timeout_s  # for the whole feed, a busy printer included
        if self.unfinished_job is not None:
            printed = self._settle_unfinished(self.unfinished_job, handle, cancel, started)
            if printed is not None:
                return printed
        while True:
            self._check_printer("the printer cannot print now")
            handle.set_progress(0.05)
            response = self.client.request(
                PRINT_JOB,
                [
                    operation_attributes(
                        self.settings.uri,
                        (NAME, "requesting-user-name", [USER_NAME]),
                        (NAME, "job-name", [JOB_NAME]),
                        (MIME_TYPE, "document-format", [self.document_format]),
                    )
                ],
                self.document,
            )
            if response.ok:
                break
            now = time.monotonic()
            if response.status in RETRY_LATER and now < deadline and not cancel.is_set():
                log.info("%s: Print-Job: %s; asking again", self.name, response.explained)
                cancel.wait(min(self.settings.poll_s, deadline - now))
                continue
            if cancel.is_set():
                raise DeviceFault("cancelled", self.name, "cancelled before the printer took the page")
            status = self._status_or_none()
            kind = fault_kind_of_reasons((status or {}).get("printer-state-reasons", []), stopping_only=True)
            raise self._fault(kind or "feeder_error", f"Print-Job refused: {response.explained}", status)
        job_id = response.first(JOB_TAG, "job-id")
        if not isinstance(job_id, int):
            raise DeviceFault("feeder_error", self.name, "Print-Job answered without a job-id")
        self.last_job_id = job_id
        handle.set_progress(0.1)
        self._wait_for_job(job_id, handle, cancel, started)
        return job_id

    def _settle_unfinished(
        self, job_id: int, handle: CommandHandle, cancel: threading.Event, started: float
    ) -> int | None:
        """Follow a job this feeder cancelled before it sends another; its id if it printed after all.

        A printer cancels a job at its next stop point (RFC 8011 5.3.8), and one that was waiting
        for paper may print the page once the tray is refilled, then report the job canceled
        with ``job-impressions-completed`` 1 (ippeveprinter does). That sheet is this feed's; a
        new job would put a second one on the table. Returns None when the job ended without a
        sheet out (or the printer no longer knows it), so a new job is sent.
        """
        try:
            job = self._job_attributes(job_id)
        except IppError as exc:
            if exc.status != NOT_FOUND:
                raise
            job = {}  # the printer forgot it
        state = job.get("job-state", [JOB_CANCELED])[0]
        if state in (JOB_CANCELED, JOB_ABORTED, JOB_COMPLETED):
            printed = state == JOB_COMPLETED or _sheets_out(job) > 0
        else:
            printed = self._wait_for_job(job_id, handle, cancel, started, taken_over=True)
        self.unfinished_job = None
        if not printed:
            return None
        log.warning(
            "%s: job %d, cancelled earlier, printed after all: its sheet is this feed's", self.name, job_id
        )
        self.last_job_id = job_id
        return job_id

    def _wait_for_job(
        self,
        job_id: int,
        handle: CommandHandle,
        cancel: threading.Event,
        started: float,
        taken_over: bool = False,
    ) -> bool:
        """Poll the job until it ends: True once it completed; a stopped printer, a bad end or the deadline is a fault.

        ``taken_over``: the job is one this feeder cancelled earlier (:meth:`_settle_unfinished`),
        so its ending canceled is no fault: it returns whether a sheet came out all the same.

        A poll the printer does not answer is asked again at the next poll (a printer on Wi-Fi
        drops a request now and then); one that stays silent until the deadline is a
        ``feeder_error`` naming the last error, not a timeout.
        """
        deadline = started + self.settings.timeout_s
        silent: IppError | None = None
        job: dict[str, list[Any]] = {}
        status: dict[str, list[Any]] | None = None
        while True:
            try:
                job = self._job_attributes(job_id)
                state = job.get("job-state", [None])[0]
                status = None if state == JOB_COMPLETED else self._printer_status()
                silent = None
            except IppError as exc:
                log.warning("%s: polling job %d: %s", self.name, job_id, exc)
                state, silent = None, exc
            if state == JOB_COMPLETED:
                return True
            if cancel.is_set():
                self._cancel_job(job_id)
                raise DeviceFault("cancelled", self.name, f"job {job_id} cancelled")
            if state == JOB_CANCELED and taken_over:
                return _sheets_out(job) > 0
            if state in (JOB_ABORTED, JOB_CANCELED):
                reasons = [
                    *job.get("job-state-reasons", []),
                    *(status or {}).get("printer-state-reasons", []),
                ]
                kind = fault_kind_of_reasons(reasons) or "feeder_error"
                verb = "aborted" if state == JOB_ABORTED else "canceled"
                raise self._fault(kind, f"job {job_id} {verb} by the printer", status, job)
            if status is not None:
                kind = fault_kind_of_reasons(status.get("printer-state-reasons", []), stopping_only=True)
                stopped = status.get("printer-state", [None])[0] == PRINTER_STOPPED
                if kind is not None or stopped or state == JOB_PROCESSING_STOPPED:
                    self._cancel_job(job_id)
                    raise self._fault(
                        kind or "feeder_error", f"job {job_id} stopped (cancelled)", status, job
                    )
            now = time.monotonic()
            if now >= deadline:
                self._cancel_job(job_id)
                if silent is not None:
                    raise DeviceFault(
                        "feeder_error",
                        self.name,
                        f"the printer at {self.settings.uri} stopped answering while job {job_id} "
                        f"was printing: {silent}",
                    )
                raise self._fault(
                    "feeder_timeout",
                    f"job {job_id} not done {now - started:.0f} s after the feed began "
                    f"(job-state {JOB_STATES.get(state, state)}; cancelled)",
                    status,
                    job,
                )
            handle.set_progress(0.5 if state == JOB_PROCESSING else 0.2)
            cancel.wait(min(self.settings.poll_s, max(deadline - now, 0.0)))

    def _job_attributes(self, job_id: int) -> dict[str, list[Any]]:
        response = self.client.request(
            GET_JOB_ATTRIBUTES,
            [
                operation_attributes(
                    self.settings.uri,
                    (INTEGER, "job-id", [job_id]),
                    (NAME, "requesting-user-name", [USER_NAME]),
                    (KEYWORD, "requested-attributes", list(JOB_ATTRIBUTES)),
                )
            ],
        )
        if not response.ok:
            raise IppError(f"Get-Job-Attributes of job {job_id}: {response.explained}", response.status)
        return response.group(JOB_TAG)

    def _status_or_none(self) -> dict[str, list[Any]] | None:
        try:
            return self._printer_status()
        except IppError:
            return None

    def _cancel_job(self, job_id: int) -> None:
        """Cancel-Job, best effort (a refusal is only logged); the next feed first follows it to its end."""
        self.unfinished_job = job_id
        try:
            response = self.client.request(
                CANCEL_JOB,
                [
                    operation_attributes(
                        self.settings.uri,
                        (INTEGER, "job-id", [job_id]),
                        (NAME, "requesting-user-name", [USER_NAME]),
                    )
                ],
            )
        except IppError as exc:
            log.warning("%s: Cancel-Job %d: %s", self.name, job_id, exc)
            return
        if not response.ok:
            log.info("%s: Cancel-Job %d: %s", self.name, job_id, response.explained)

    def _fault(
        self,
        kind: str,
        what: str,
        printer: dict[str, list[Any]] | None,
        job: dict[str, list[Any]] | None = None,
    ) -> DeviceFault:
        """A fault of ``kind``: its advice, what happened, and the printer's and job's own words."""
        printer, job = printer or {}, job or {}
        state = printer.get("printer-state", [None])[0]
        message = _join(
            _FAULT_ADVICE.get(kind, ""),
            what,
            f"printer-state {PRINTER_STATES[state]}" if state in PRINTER_STATES else "",
            _describe_reasons("printer-state-reasons", printer.get("printer-state-reasons")),
            _describe_reasons("job-state-reasons", job.get("job-state-reasons")),
            _quoted(job.get("job-state-message", [""])[0] or printer.get("printer-state-message", [""])[0]),
        )
        return DeviceFault(kind, self.name, message)


def _sheets_out(job: dict[str, list[Any]]) -> int:
    """How many sheets (or impressions, if the printer counts only those) the job put out."""
    counts = [job.get(name, [0])[0] for name in ("job-media-sheets-completed", "job-impressions-completed")]
    return max((c for c in counts if isinstance(c, int)), default=0)


def _quoted(text: Any) -> str:
    said = str(text or "").strip()
    return f"the printer says {said!r}" if said else ""
