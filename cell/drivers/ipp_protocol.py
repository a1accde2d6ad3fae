"""The paper feeder's IPP/1.1 client: the binary message, its codes, and the HTTP POST that carries it.

A request is one message (RFC 8010 3.1): version, operation-id, request-id, attribute groups of
tagged values, end-of-attributes, then the document. :func:`encode_request` packs it with
``struct``; :func:`decode_response` reads the printer's answer into an :class:`IppResponse` (an
answer cut short or malformed is an :class:`IppError`, never an IndexError).
:class:`IppClient` sends each request as an HTTP POST of ``application/ipp`` (``http.client``,
HTTPS for ``ipps://``) to the printer :func:`split_printer_uri` reads from its URI, and checks
that the answer is IPP and answers that request.

Only the wire is here, with the protocol's own codes (operations, status codes, value tags,
printer and job states). What the feeder asks of the printer, and what the printer's answers
mean for a feed, are :mod:`cell.drivers.ipp_feeder`'s.
"""

from __future__ import annotations

import http.client
import ssl
import struct
import threading
import urllib.parse
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

IPP_PORT = 631
REQUEST_TIMEOUT_S = 10.0  #: one HTTP request's socket timeout (connect, send, receive)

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
