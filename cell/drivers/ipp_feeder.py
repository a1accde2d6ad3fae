"""The paper feeder as the paper built it: a printer that prints one blank page, over IPP.

In PaperBot a cheap inkjet printer loads each sheet by printing a blank page onto the folding
table. Every network printer speaks the Internet Printing Protocol (IPP/1.1, RFC 8011; IPP
Everywhere, PWG 5100.14), so this driver is a small IPP client on the standard library:
``http.client`` for the HTTP POST of ``application/ipp`` and ``struct`` for the binary message
(version, operation-id, request-id, attribute groups of tagged values, end-of-attributes, then
the document).

The message, its codes and the HTTP transport are :mod:`cell.drivers.ipp_protocol`; the blank
page in each format is :mod:`cell.drivers.blank_page_documents`. This module is the device:
what it asks the printer, and what the answers mean for a feed.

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

import logging
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

from cell.devices.handles import CommandHandle, DeviceFault, failed_handle
from cell.devices.lifecycle import DeviceOpenError
from cell.drivers.blank_page_documents import DOCUMENT_FORMATS, PDF, blank_document
from cell.drivers.ipp_protocol import (
    CANCEL_JOB,
    GET_JOB_ATTRIBUTES,
    INTEGER,
    JOB_ABORTED,
    JOB_CANCELED,
    JOB_COMPLETED,
    JOB_PROCESSING,
    JOB_PROCESSING_STOPPED,
    JOB_STATES,
    JOB_TAG,
    KEYWORD,
    MIME_TYPE,
    NAME,
    PRINT_JOB,
    PRINTER_STATES,
    PRINTER_STOPPED,
    PRINTER_TAG,
    REQUEST_TIMEOUT_S,
    IppClient,
    IppError,
    operation_attributes,
)

log = logging.getLogger(__name__)

USER_NAME = "paperbot"
JOB_NAME = "paperbot blank sheet"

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
