"""The IPP paper feeder against a real IPP printer: CUPS's ``ippeveprinter`` (package cups-ipp-utils).

One file on purpose (over 500 lines): every test shares the print commands that make a page jam
or the tray run empty, and the pages read back with libcups. The printer itself, its private
D-Bus and the fixtures that start them are in tests/ipp_printer.py (shared with the all-real
cells' tests).

Each test starts its own printer on a free port and stops it (and the print commands it ran, one
process group) by its PID. ``ippeveprinter`` needs a D-Bus to start (its DNS-SD client connects
to the system bus even with ``-r off``); a private ``dbus-daemon`` on a socket in a temporary
directory, named by ``DBUS_SYSTEM_BUS_ADDRESS``, is enough: no avahi, nothing system-wide.

Addresses: ``ippeveprinter -n HOST`` must open an IPv4 and an IPv6 listener on HOST, so a bare
``127.0.2.N`` makes it exit ("Unable to create IPv6 listener"); ``-n localhost`` keeps it on
loopback only (127.0.0.1 and ::1) and the free port keeps the tests apart. The unreachable
printer has its own loopback address, 127.0.2.N.

The print command (``-c``) plays the printer's mechanism: ``ippevepcl`` (CUPS's raster to PCL
converter, which reads the page with libcups and fails the job on a raster it cannot read), a
script that reports ``STATE: +media-jam`` and exits 1 (ippeveprinter then aborts the job and
keeps the reason in ``printer-state-reasons``), or one that never finishes. An empty tray is
set, and refilled, on ippeveprinter's own media page (``GET /media``), as a person would: the
printer then holds a job, reporting ``media-needed``, and prints it once the tray is refilled.

Without ippeveprinter or dbus-daemon the emulator tests skip, naming what is missing; with the
environment variable CI set they fail instead.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import re
import sys
import textwrap
import time
import urllib.parse
import urllib.request
from pathlib import Path

import pytest

from cell.config import CellConfigError
from cell.devices.handles import CommandHandle, HandleState
from cell.devices.lifecycle import DeviceOpenError
from cell.drivers.blank_page_documents import blank_pdf, blank_pwg_raster, blank_urf
from cell.drivers.ipp_feeder import IppFeeder, IppFeederSettings, fault_kind_of_reasons
from cell.drivers.ipp_protocol import JOB_CANCELED, PRINTER_TAG, decode_response, encode_request
from cell.factory import build_airplane_cell
from cell.tasks import load_cell_config
from tests import ipp_printer
from tests.helpers import free_port, wait_for, wait_until
from tests.ipp_printer import Printer, _unavailable, print_command, script

# The printer's fixtures (tests/ipp_printer.py), named in this module so that its tests can ask for them
system_bus = ipp_printer.system_bus
start_printer = ipp_printer.start_printer

_next_address = iter(range(10, 250))


def own_loopback() -> str:
    """A loopback address of this module's own, 127.0.2.N."""
    return f"127.0.2.{next(_next_address)}"


def run(handle: CommandHandle) -> HandleState:
    """Poll ``handle`` as the tree does until it is resolved (cancelled if it never is)."""
    try:
        return wait_for(handle)
    except AssertionError:
        handle.cancel()
        raise


def feeder_for(printer: Printer, **settings: object) -> IppFeeder:
    return IppFeeder(
        "feeder", IppFeederSettings(printer.uri, **{"timeout_s": 10.0, "poll_s": 0.1, **settings})
    )


def set_main_tray(printer: Printer, sheets: int) -> None:
    """Set the main tray's paper level on ippeveprinter's own media page, as a person refilling it would.

    The page's form (GET /media) has, per tray, selects ``sizeN``, ``typeN`` and ``levelN``; the
    form is sent back as a browser would, with the main tray's level changed.
    """
    media = printer.uri.replace("ipp://", "http://").replace("/ipp/print", "/media")
    page = urllib.request.urlopen(media, timeout=5).read().decode()
    main = re.search(r'<th>main:</th><td><select name="size(\d+)"', page)
    assert main, "ippeveprinter's media page has no main tray"
    form = {}
    for name, options in re.findall(r'<select name="([^"]+)">(.*?)</select>', page, re.S):
        values = [value if value is not None else text for value, text in _options(options)]
        chosen = [v for (v, selected) in zip(values, _selected(options), strict=True) if selected]
        form[name] = (chosen or values)[0]  # a browser sends the first option when none is selected
    form[f"level{main.group(1)}"] = str(sheets)
    urllib.request.urlopen(f"{media}?{urllib.parse.urlencode(form)}", timeout=5).read()


def _options(html: str) -> list[tuple[str | None, str]]:
    return [
        (v if v or 'value=""' in o else None, t)
        for o, v, t in re.findall(r'(<option(?: value="([^"]*)")?[^>]*>)([^<]*)', html)
    ]


def _selected(html: str) -> list[bool]:
    return ["selected" in o for o in re.findall(r"<option[^>]*>", html)]


def job_state(feeder: IppFeeder, job_id: int) -> int:
    """The job's state, asked of the printer with the feeder's own client."""
    return feeder._job_attributes(job_id)["job-state"][0]


def job_cancelled(feeder: IppFeeder, job_id: int) -> bool:
    """Whether the printer took the Cancel-Job: canceled, or on its way (RFC 8011 5.3.8: a job
    still processing says ``processing-to-stop-point`` until it stops; ippeveprinter's jobs stop
    when their print command ends)."""
    job = feeder._job_attributes(job_id)
    return job["job-state"][0] == JOB_CANCELED or (
        job["job-state"][0] == 5 and "processing-to-stop-point" in job["job-state-reasons"]
    )


# -- the pages, read back with libcups (what ippeveprinter's raster commands use) --------------------


def read_raster(path: Path) -> list[dict[str, object]]:
    """Every page of a PWG or URF raster file as libcups reads it: header fields and distinct lines."""
    name = ctypes.util.find_library("cups")
    if name is None:
        _unavailable("libcups is not installed (it comes with cups-ipp-utils)")
    cups = ctypes.CDLL(name)
    cups.cupsRasterOpen.restype = ctypes.c_void_p
    cups.cupsRasterOpen.argtypes = [ctypes.c_int, ctypes.c_int]
    cups.cupsRasterReadHeader2.argtypes = [ctypes.c_void_p, ctypes.c_char_p]
    cups.cupsRasterReadPixels.restype = ctypes.c_uint
    cups.cupsRasterReadPixels.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_uint]
    cups.cupsRasterClose.argtypes = [ctypes.c_void_p]
    pages: list[dict[str, object]] = []
    fd = os.open(path, os.O_RDONLY)
    raster = cups.cupsRasterOpen(fd, 0)  # CUPS_RASTER_READ
    try:
        header = ctypes.create_string_buffer(1796)  # cups_page_header2_t
        while cups.cupsRasterReadHeader2(raster, header):
            raw = header.raw

            def field(offset: int, raw: bytes = raw) -> int:
                return int.from_bytes(raw[offset : offset + 4], sys.byteorder)  # libcups swapped it

            width, height, bytes_per_line = field(372), field(376), field(392)
            line = ctypes.create_string_buffer(bytes_per_line)
            lines, read = set(), 0
            for _ in range(height):
                if cups.cupsRasterReadPixels(raster, line, bytes_per_line) != bytes_per_line:
                    break
                read += 1
                lines.add(line.raw)
            pages.append(
                {
                    "media_class": raw[:64].rstrip(b"\0"),
                    "dpi": (field(276), field(280)),
                    "size": (width, height),
                    "bits": field(388),
                    "color_space": field(400),
                    "lines_read": read,
                    "lines": lines,
                }
            )
    finally:
        cups.cupsRasterClose(raster)
        os.close(fd)
    return pages


def check_blank_pdf(data: bytes) -> None:
    """One page of US letter, and every cross-reference entry pointing at its object."""
    assert data.startswith(b"%PDF-1.") and data.rstrip().endswith(b"%%EOF")
    assert b"/Count 1" in data and b"/MediaBox [0 0 612 792]" in data
    xref = int(re.search(rb"startxref\n(\d+)\n", data).group(1))
    assert data[xref:].startswith(b"xref\n0 5\n")
    entries = data[xref:].split(b"\n")[3:7]
    for number, entry in enumerate(entries, start=1):
        assert len(entry) == 19 and entry.endswith(b" 00000 n ")  # 20 bytes with the newline
        assert data[int(entry[:10]) :].startswith(b"%d 0 obj\n" % number)


# -- without a printer --------------------------------------------------------------------------------


def test_reasons_map_to_fault_kinds():
    assert fault_kind_of_reasons(["media-jam-error"]) == "misfeed"
    assert fault_kind_of_reasons(["media-empty", "media-jam-report"]) == "misfeed"  # a jam first
    assert fault_kind_of_reasons(["media-needed"]) == "paper_out"
    assert fault_kind_of_reasons(["media-empty-report"]) == "paper_out"
    assert fault_kind_of_reasons(["media-empty-warning"], stopping_only=True) is None  # maybe another tray
    assert fault_kind_of_reasons(["media-empty-error"], stopping_only=True) == "paper_out"
    assert fault_kind_of_reasons(["media-needed-warning"], stopping_only=True) == "paper_out"
    assert fault_kind_of_reasons(["media-jam-warning"], stopping_only=True) == "misfeed"
    assert fault_kind_of_reasons(["media-jam-report", "media-needed-report"], stopping_only=True) is None
    assert fault_kind_of_reasons(["none", "media-low-warning", "door-open"]) is None


def test_messages_encode_and_decode_per_rfc_8010():
    message = encode_request(
        0x000B,
        7,
        [(0x01, [(0x47, "attributes-charset", ["utf-8"]), (0x44, "requested-attributes", ["a", "b"])])],
        version=(2, 0),
    )
    assert message[:8] == bytes([2, 0, 0x00, 0x0B, 0, 0, 0, 7])
    assert message[8:9] == b"\x01" and message.endswith(b"\x03")
    # an additional value has an empty name: tag, 0x0000, value length, value
    assert b"\x44\x00\x14requested-attributes\x00\x01a\x44\x00\x00\x00\x01b" in message
    answer = (
        bytes([1, 1, 0x04, 0x06, 0, 0, 0, 7])  # client-error-not-found to request 7
        + b"\x04"
        + b"\x23\x00\x0dprinter-state\x00\x04\x00\x00\x00\x05"
        + b"\x34\x00\x09media-col\x00\x00"  # a collection with one member
        + b"\x4a\x00\x00\x00\x0amedia-type"
        + b"\x44\x00\x00\x00\x0astationery"
        + b"\x37\x00\x00\x00\x00"
        + b"\x35\x00\x04info\x00\x0b\x00\x02en\x00\x05hello"  # textWithLanguage
        + b"\x03"
    )
    response = decode_response(answer)
    assert (response.status_name, response.request_id, response.ok) == ("client-error-not-found", 7, False)
    printer = response.group(PRINTER_TAG)
    assert printer == {"printer-state": [5], "media-col": [{"media-type": ["stationery"]}], "info": ["hello"]}


def test_blank_pages_read_back_as_blank_letter_pages(tmp_path):
    check_blank_pdf(blank_pdf())
    for name, data, dpi, bits, white in (
        ("gray.pwg", blank_pwg_raster(300, "sgray_8"), 300, 8, b"\xff"),
        ("black.pwg", blank_pwg_raster(600, "black_1"), 600, 1, b"\x00"),
        ("gray.urf", blank_urf(600), 600, 8, b"\xff"),
    ):
        (tmp_path / name).write_bytes(data)
        [page] = read_raster(tmp_path / name)
        width, height = round(8.5 * dpi), 11 * dpi
        assert page["media_class"] == b"PwgRaster" and page["dpi"] == (dpi, dpi), name
        assert page["size"] == (width, height) and page["bits"] == bits, name
        assert page["lines_read"] == height, name
        assert page["lines"] == {white * ((width * bits + 7) // 8)}, name


def test_cell_file_ipp_feeder_entries(tmp_path):
    cell = textwrap.dedent("""\
        name: printer-cell
        devices:
          folder:  {type: sim_arm, tool: gripper, park: [200, 250, 300]}
          presser: {type: sim_arm, tool: presser, park: [450, 250, 300]}
          feeder:  {type: ipp_feeder, uri: "URI"}
          holders: {type: sim_holder_rack}
          cameras: {type: sim_cameras}
        """)
    path = tmp_path / "cell.yaml"
    for uri in ("ipp://127.0.0.1:8631/ipp/print", "ipps://printer.lab/ipp/print", "ipp://[::1]/ipp/print"):
        path.write_text(cell.replace("URI", uri))
        config = load_cell_config(path)
        assert config.devices.feeder.uri == uri and not config.simulated
        assert (config.devices.feeder.timeout_s, config.devices.feeder.document_format) == (25.0, None)
    for uri, why in (
        ("http://127.0.0.1/ipp/print", "is not an ipp:// or ipps:// printer URI"),
        ("ipp://127.0.0.1:631", "names no printer path"),
        ("ipp:///ipp/print", "names no printer host"),
        ("ipp://127.0.0.1:99999/ipp/print", "out of range"),
    ):
        path.write_text(cell.replace("URI", uri))
        with pytest.raises(CellConfigError) as err:
            load_cell_config(path)
        assert f"{path}:5: devices.feeder.uri" in str(err.value) and why in str(err.value), uri
    path.write_text(cell.replace('uri: "URI"', 'uri: "ipp://p/ipp/print", document_format: text/plain'))
    with pytest.raises(CellConfigError, match=r":5: devices.feeder.document_format"):
        load_cell_config(path)


def test_an_unreachable_printer_is_a_one_line_open_error():
    host = own_loopback()
    uri = f"ipp://{host}:{free_port(host)}/ipp/print"  # nothing listens there
    feeder = IppFeeder("feeder", IppFeederSettings(uri))
    with pytest.raises(DeviceOpenError) as err:
        feeder.open()
    assert str(err.value) == f"feeder ({uri}): connection refused"
    assert err.value.address == uri and "\n" not in str(err.value)
    assert feeder.feed_sheet().fault.kind == "not_open"


# -- against ippeveprinter --------------------------------------------------------------------------


def test_open_reads_the_printer_attributes(start_printer, tmp_path):
    printer = start_printer(print_command(tmp_path))
    feeder = feeder_for(printer)
    feeder.open()
    try:
        assert feeder.printer["printer-state"] == [3]  # idle
        assert feeder.printer["printer-is-accepting-jobs"] == [True]
        assert feeder.printer["printer-state-reasons"] == ["none"]
        assert "na_letter_8.5x11in" in feeder.printer["media-ready"]
        # ippeveprinter's default formats have no PDF: the page is PWG raster at its lowest resolution
        assert (
            feeder.document_format == "image/pwg-raster"
            and feeder.document_note == "PWG raster sgray_8 300 dpi"
        )
        info = feeder.describe()
        assert (info["state"], info["error"], info["model"]) == ("idle", "", "PaperBot Test Feeder")
    finally:
        feeder.close()
    wrong_path = IppFeeder("feeder", IppFeederSettings(printer.uri.replace("/ipp/print", "/ipp/nothing")))
    with pytest.raises(
        DeviceOpenError, match=r"/ipp/nothing\): Get-Printer-Attributes: client-error-not-found"
    ):
        wrong_path.open()
    with pytest.raises(DeviceOpenError, match=r"does not take application/pdf \(document-format-supported: "):
        feeder_for(printer, document_format="application/pdf").open()


def test_a_feed_prints_one_blank_page_and_succeeds(start_printer, tmp_path):
    printer = start_printer(print_command(tmp_path))
    fed: list[bool] = []
    feeder = IppFeeder(
        "feeder",
        IppFeederSettings(printer.uri, timeout_s=10.0, poll_s=0.1),
        on_sheet_fed=lambda: fed.append(True),
    )
    feeder.open()
    try:
        handle = feeder.feed_sheet()
        assert handle.state is HandleState.PENDING  # returned at once; the worker prints
        assert run(handle) is HandleState.DONE, handle.fault
        assert handle.result is True and fed == [True] and feeder.sheets_fed == 1
        assert job_state(feeder, feeder.last_job_id) == 9  # completed, as the printer says
    finally:
        feeder.close()
    [page] = printer.spooled(".pwg")
    assert page.read_bytes() == feeder.document
    [read] = read_raster(page)
    assert read["size"] == (2550, 3300) and read["lines"] == {b"\xff" * 2550}
    assert feeder.feed_sheet().fault.kind == "not_open"  # closed


@pytest.mark.parametrize(
    ("formats", "wanted", "suffix"),
    [("application/pdf", None, ".pdf"), (None, "image/urf", ".urf")],
    ids=["pdf-printer", "urf-configured"],
)
def test_the_page_goes_in_the_format_the_printer_takes(start_printer, tmp_path, formats, wanted, suffix):
    # ippevepcl reads rasters only: a PDF printer gets a command that takes the file and succeeds
    pdf = suffix == ".pdf"
    command = script(tmp_path, "take.sh", 'cat "$1" > /dev/null\n') if pdf else print_command(tmp_path)
    printer = start_printer(command, formats)
    feeder = feeder_for(printer, document_format=wanted)
    feeder.open()
    try:
        assert feeder.document_format == (wanted or formats)
        handle = feeder.feed_sheet()
        assert run(handle) is HandleState.DONE, handle.fault
    finally:
        feeder.close()
    [document] = printer.spooled(suffix)
    if pdf:
        check_blank_pdf(document.read_bytes())
    else:  # ippeveprinter's urf-supported says RS600
        [page] = read_raster(document)
        assert page["dpi"] == (600, 600) and page["lines"] == {b"\xff" * 5100}


@pytest.mark.parametrize(
    ("reason", "kind", "words"),
    [
        ("media-jam", "misfeed", "paper jam"),
        ("media-empty", "paper_out", "a person must refill the tray"),
        ("media-needed", "paper_out", "a person must refill the tray"),
        (None, "feeder_error", "aborted by the printer"),
    ],
)
def test_what_the_printer_reports_becomes_the_fault(start_printer, tmp_path, reason, kind, words):
    state = f'echo "STATE: +{reason}" >&2\n' if reason else ""
    command = script(tmp_path, "fail.sh", state + 'echo "ERROR: the mechanism stopped" >&2\nexit 1\n')
    printer = start_printer(command)
    feeder = feeder_for(printer)
    feeder.open()
    try:
        handle = feeder.feed_sheet()
        assert run(handle) is HandleState.FAILED
        fault = handle.fault
        assert (fault.kind, fault.device) == (kind, "feeder")
        assert words in fault.message
        aborted = f"job {feeder.last_job_id} aborted by the printer" in fault.message
        # a reason the printer shows while the job still prints may reach the feeder first: it stops the
        # job, and the printer's message is then what it said at that moment (the job still printing)
        stopped = f"job {feeder.last_job_id} stopped (cancelled)" in fault.message
        assert aborted or (stopped and reason is not None), fault.message
        if aborted:
            assert "the mechanism stopped" in fault.message  # the printer's own words on the abort
        else:
            assert "the printer says 'Job printing.'" in fault.message
        if reason and aborted:
            assert f"printer-state-reasons: {reason}-report" in fault.message  # idle again: a report
        elif reason:
            assert f"printer-state-reasons: {reason}-" in fault.message  # as the printer said it then
        assert feeder.sheets_fed == 0
    finally:
        feeder.close()


def test_an_empty_tray_is_paper_out_until_refilled_and_no_sheet_is_printed_twice(start_printer, tmp_path):
    printer = start_printer(print_command(tmp_path))
    set_main_tray(printer, 0)
    feeder = feeder_for(printer, timeout_s=60.0)
    feeder.open()  # an empty tray does not keep the printer from opening
    try:
        for _attempt in range(2):
            handle = feeder.feed_sheet()
            assert run(handle) is HandleState.FAILED
            # from the printer's state reasons, not the 60 s timeout (which would be feeder_timeout)
            assert handle.fault.kind == "paper_out", handle.fault.message
            assert "a person must refill the tray" in handle.fault.message
            assert "media-needed" in handle.fault.message  # the printer holds the job, waiting for paper
        assert len(printer.spooled(".pwg")) == 1  # the second feed sent no second job
        set_main_tray(printer, 250)  # a person refills the tray: the printer prints the held job
        handle = feeder.feed_sheet()
        assert run(handle) is HandleState.DONE, handle.fault
        assert feeder.last_job_id == 1 and feeder.unfinished_job is None
        assert len(printer.spooled(".prn")) == 1 and len(printer.spooled(".pwg")) == 1  # one sheet
    finally:
        feeder.close()


def test_a_feed_that_does_not_finish_times_out_and_its_job_is_cancelled(start_printer, tmp_path):
    printer = start_printer(script(tmp_path, "slow.sh", 'echo "INFO: feeding" >&2\nexec sleep 60\n'))
    feeder = feeder_for(printer, timeout_s=1.0)
    feeder.open()
    try:
        started = time.monotonic()
        handle = feeder.feed_sheet()
        assert run(handle) is HandleState.FAILED
        assert time.monotonic() - started >= 1.0  # not before its timeout (a load can only make it later)
        assert handle.fault.kind == "feeder_timeout"
        assert "not done 1 s after the feed began (job-state processing; cancelled)" in handle.fault.message
        assert job_cancelled(feeder, feeder.last_job_id)
    finally:
        feeder.close()


def test_cancelling_a_feed_cancels_its_job(start_printer, tmp_path):
    printer = start_printer(script(tmp_path, "slow.sh", "exec sleep 60\n"))
    feeder = feeder_for(printer)
    feeder.open()
    try:
        handle = feeder.feed_sheet()

        def at_the_printer() -> bool:
            assert handle.poll() is HandleState.PENDING  # the 60 s print job cannot have ended
            return feeder.last_job_id is not None and handle.progress >= 0.2

        wait_until(at_the_printer, "the job to be at the printer")
        handle.cancel()
        assert handle.state is HandleState.CANCELLED
        # the worker sends Cancel-Job at its next poll
        wait_until(lambda: job_cancelled(feeder, feeder.last_job_id), "the printer to cancel the job")
    finally:
        feeder.close()


def test_the_factory_builds_the_feeder_and_its_sheet_lands_on_the_simulated_table(start_printer, tmp_path):
    printer = start_printer(print_command(tmp_path))
    path = tmp_path / "cell.yaml"
    path.write_text(
        textwrap.dedent(f"""\
            name: printer-cell
            devices:
              folder:  {{type: sim_arm, tool: gripper, park: [200, 250, 300]}}
              presser: {{type: sim_arm, tool: presser, park: [450, 250, 300]}}
              feeder:  {{type: ipp_feeder, uri: "{printer.uri}", timeout_s: 10, poll_s: 0.1}}
              holders: {{type: sim_holder_rack}}
              cameras: {{type: sim_cameras}}
            """)
    )
    cell, world = build_airplane_cell(load_cell_config(path), seed=1)
    assert isinstance(cell.feeder, IppFeeder) and cell.kind == "mixed"
    cell.open()
    try:
        assert world.sheet is None
        assert run(cell.feeder.feed_sheet()) is HandleState.DONE
        assert world.sheet is not None  # the printed sheet is on the (simulated) table
        second = cell.feeder.feed_sheet()  # the printer prints, but the table is not clear
        assert run(second) is HandleState.FAILED and second.fault.kind == "table_occupied"
        assert len(printer.spooled(".pwg")) == 2
    finally:
        assert cell.close() == []
