"""The dashboard in a real browser: Debian's Chromium, headless, driven by Selenium through Debian's chromedriver.

A run of the simulated cell and ``paperbot serve`` (this file's own loopback address,
127.0.0.231) as processes; the run's page is loaded once and must follow the run without a
reload (the trials done and the running node change); "stop after this trial" is pressed and
the run ends paused once its trial in progress is recorded, and resumes from the command line.
Nothing downloads a browser: without ``chromium`` and ``chromium-driver`` (apt) the test is
skipped with the reason, and fails where CI is set (``.ci/run`` installs them).

Off the machine (:func:`tests.web_processes.off_machine_address`: a dashboard bound to an address
that is not loopback, in a network namespace whose only device is its loopback), the page is
read-only without the token, a stop forged from the page without it is refused and changes
nothing, and the page opened with the token stops the run.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from cell.runtime.stop_request import STOP_REQUEST_FILE
from tests.helpers import WAIT_S, killed_if_left, tick_log_line, unavailable
from tests.web_processes import (
    CLI,
    dashboard,
    off_machine_address,
    start_run,
    status_of,
)

pytestmark = pytest.mark.slow(seconds=70)

HOST = "127.0.0.231"  # this file's own loopback address (tests/test_web_dashboard.py has .230)
CHROMIUM = shutil.which("chromium")
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"
SCREENSHOTS = os.environ.get("PAPERBOT_SCREENSHOTS")  # a folder: the test also saves its screenshots there


@contextlib.contextmanager
def chromium() -> Iterator[Any]:
    """Headless Chromium (the system's) under Selenium, or a skip with the reason (a failure under CI)."""
    if CHROMIUM is None or not Path(CHROMIUM).exists() or not Path(CHROMEDRIVER).exists():
        unavailable(
            "Debian's chromium and chromium-driver are not installed (apt-get install chromium chromium-driver)"
        )
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        unavailable("selenium is not installed (pip install -e '.[test]')")
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for argument in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--window-size=1400,1800",
    ):
        options.add_argument(argument)
    driver = webdriver.Chrome(service=Service(executable_path=CHROMEDRIVER), options=options)
    try:
        yield driver
    finally:
        driver.quit()


@pytest.fixture
def browser():
    """A headless Chromium on this machine's network."""
    with chromium() as driver:
        yield driver


@pytest.fixture
def browser_off_machine():
    """A headless Chromium and the address of a dashboard off the machine, in a network namespace of their own."""
    with off_machine_address() as address, chromium() as driver:
        yield driver, address


def waiting(driver):
    """Selenium's wait on ``driver``, polling often, with the tests' ceiling (imported once the fixture found Selenium)."""
    from selenium.webdriver.support.wait import WebDriverWait

    return WebDriverWait(driver, WAIT_S, poll_frequency=0.05)


def text_of(driver, element_id: str) -> str:
    from selenium.common.exceptions import NoSuchElementException, StaleElementReferenceException

    try:
        return driver.find_element("id", element_id).text
    except (NoSuchElementException, StaleElementReferenceException):  # replaced by an update meanwhile
        return ""


def test_the_run_page_follows_the_run_live_and_stops_it_after_the_trial(browser, tmp_path):
    runs = tmp_path / "runs"
    runs.mkdir()
    run_dir = runs / "live"
    wait = waiting(browser)
    with killed_if_left(start_run(run_dir, trials=3, sim_speed=10)) as proc:
        tick_log_line(run_dir, proc, event="run_started")
        with dashboard(runs, HOST) as (base, _token):
            browser.get(f"{base}/run/live")
            assert "live" in browser.title
            browser.execute_script("window.loadedOnce = true")  # gone if the page reloaded
            first_done = wait.until(lambda d: text_of(d, "trials-done"))  # "" while an update replaces it
            first_node = wait.until(lambda d: text_of(d, "running-node"))
            wait.until(lambda d: text_of(d, "running-node") not in ("", first_node))
            wait.until(lambda d: text_of(d, "trials-done") not in ("", first_done))
            assert browser.execute_script("return window.loadedOnce === true"), "the page reloaded"
            wait.until(
                lambda d: d.find_elements("css selector", "#reward-chart circle")
            )  # the trial, charted
            assert browser.find_elements("css selector", "#tree li.on-branch"), "the running branch is marked"
            loaded = "return [...document.querySelectorAll('#files img')].map(i => i.complete && i.naturalWidth > 0)"
            wait.until(
                lambda d: (shown := d.execute_script(loaded)) and all(shown)
            )  # the trial's images, served
            if SCREENSHOTS:
                browser.save_screenshot(str(Path(SCREENSHOTS) / "dashboard-run.png"))
            before = status_of(run_dir)
            browser.find_element("id", "stop-after-trial").click()
            wait.until(lambda d: "stop once the trial in progress is recorded" in text_of(d, "notice"))
            proc.communicate(timeout=WAIT_S)
            wait.until(lambda d: "paused" in text_of(d, "progress"))
            if SCREENSHOTS:
                browser.save_screenshot(str(Path(SCREENSHOTS) / "dashboard-paused.png"))
                browser.get(base + "/")
                browser.save_screenshot(str(Path(SCREENSHOTS) / "dashboard-runs.png"))
    assert proc.returncode == 130
    after = status_of(run_dir)
    assert after["state"] == "paused" and "after the trial" in after["reason"]
    assert after["trial_in_progress"] is None
    recorded = after["trials_completed"] + after["trials_failed"]
    assert recorded >= before["trials_completed"] + before["trials_failed"] + (
        1 if before["trial_in_progress"] else 0
    )
    resumed = subprocess.run(
        CLI + ["resume", str(run_dir), "--quiet"], capture_output=True, text=True, timeout=WAIT_S
    )
    assert resumed.returncode == 0, resumed.stderr
    assert status_of(run_dir)["state"] == "completed"


STOP_WITHOUT_TOKEN = """
const done = arguments[arguments.length - 1];
fetch(arguments[0], {method: "POST", body: new URLSearchParams({after_trial: "1"})})
    .then(async (answer) => done([answer.status, await answer.text()]))
    .catch((error) => done([0, String(error)]));
"""


def test_off_the_machine_the_page_is_read_only_without_the_token_and_the_token_stops_the_run(
    browser_off_machine, tmp_path
):
    browser, address = browser_off_machine
    runs = tmp_path / "runs"
    runs.mkdir()
    run_dir = runs / "night"
    wait = waiting(browser)
    with killed_if_left(start_run(run_dir, trials=3, sim_speed=10)) as proc:
        tick_log_line(run_dir, proc, event="run_started")
        with dashboard(runs, address) as (base, token):
            browser.get(f"{base}/run/night")
            wait.until(lambda d: text_of(d, "trials-done"))  # the live page, read
            assert not browser.find_elements("id", "stop-after-trial"), "controls shown without the token"
            assert "Read-only: the controls need the dashboard's token" in browser.page_source
            assert token not in browser.page_source
            status, answer = browser.execute_async_script(STOP_WITHOUT_TOKEN, f"{base}/run/night/stop")
            assert (status, answer) == (403, "the controls need the dashboard's token")
            assert not (run_dir / STOP_REQUEST_FILE).exists() and proc.poll() is None
            assert status_of(run_dir)["state"] == "running"
            browser.get(f"{base}/run/night?token={token}")
            wait.until(lambda d: d.find_elements("id", "stop-after-trial")).pop().click()
            wait.until(lambda d: "stop once the trial in progress is recorded" in text_of(d, "notice"))
            proc.communicate(timeout=WAIT_S)
    assert proc.returncode == 130
    after = status_of(run_dir)
    assert after["state"] == "paused" and "after the trial" in after["reason"]
