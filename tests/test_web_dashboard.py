"""``paperbot serve`` and ``paperbot stop``: the dashboard's routes, its file guard and token, and real runs stopped.

The routes run in Starlette's TestClient over a finished run of the simulated cell; the live
tests start ``paperbot run`` and ``paperbot serve`` as processes (this file's own loopback
address, 127.0.0.230), follow the event stream until the progress changes, and stop a run after
its trial in progress from the dashboard and from the command line.
"""

from __future__ import annotations

import html
import json
import os
import re
import shutil
import stat
import subprocess
from pathlib import Path

import pytest

pytest.importorskip("starlette", reason="the web extra: pip install -e '.[web]'")
httpx = pytest.importorskip("httpx", reason="the test extra: pip install -e '.[test]'")

from starlette.testclient import TestClient  # noqa: E402

from cell.runtime.web.app import create_app  # noqa: E402
from cell.runtime.web.guard import inside  # noqa: E402
from cell.runtime.web.token import TOKEN_FILE, load_or_make  # noqa: E402
from tests.helpers import WAIT_S, finished_run, killed_if_left, tick_log_line, unavailable  # noqa: E402
from tests.web_processes import CLI, dashboard, start_run, status_of  # noqa: E402

pytestmark = pytest.mark.slow(seconds=60)

HOST = "127.0.0.230"  # this file's own loopback address (tests/test_web_browser.py has .231)
OUTSIDER = ("192.0.2.7", 40000)  # a client on the lab network (TEST-NET-1), not on loopback


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A folder holding one finished run with faults (3 trials)."""
    folder = tmp_path_factory.mktemp("runs")
    finished_run(folder / "night", "airplane", 3, faults="fold_slip=0.3", seed=1)
    return folder


def client(runs: Path, who: tuple[str, int] = ("127.0.0.1", 40000), bind: str = "127.0.0.1") -> TestClient:
    token = load_or_make(runs)
    return TestClient(create_app([runs], token, bind_host=bind), base_url=f"http://{bind}:8765", client=who)


def token_of(runs: Path) -> str:
    return (runs / TOKEN_FILE).read_text().strip()


# -- pages ----------------------------------------------------------------------------------------------


def test_the_runs_list_shows_state_task_strategy_trials_best_with_its_unit_and_faults(runs):
    page = client(runs).get("/")
    assert page.status_code == 200
    row = re.search(r"<tr><td><a href='/run/night'>night</a>.*?</tr>", page.text)
    assert row, page.text
    cells = re.findall(r"<td>(.*?)</td>", row.group(0))
    status = status_of(runs / "night")
    assert "completed" in cells[1] and cells[2] == "airplane" and cells[3] == "random"
    assert cells[4] == "3/3 (0 failed)"
    assert cells[5] == f"{status['best']['reward']:.3f} m (trial {status['best']['trial']})"
    assert "ago" in cells[6] and "fold_slip" in cells[7]
    listed = client(runs).get("/runs.json").json()["night"]
    assert listed["trials_completed"] == 3 and listed["faults_seen"]["fold_slip"] >= 1


def test_a_runs_page_shows_progress_chart_tree_log_and_saved_files_and_loads_nothing_from_elsewhere(runs):
    page = client(runs).get("/run/night").text
    assert "3 of 3</b>" in page
    assert "<svg id='reward-chart'" in page and page.count("<circle") == 3
    assert "data-path='airplane_run'" in page and "data-path='airplane_run.run_all_trials.trial_loop'" in page
    assert "run_ended" in page  # the latest tick-log lines, as paperbot log prints them
    assert "/run/night/files/trials/0001/landing_near.jpg" in page
    assert "fold_slip" in page  # faults seen
    assert not re.search(r"""(src|href|action)=['"]?(https?:)?//""", page), (
        "everything comes from the dashboard"
    )
    assert "data-events='/run/night/events'" in page or 'data-events="/run/night/events"' in page


def cli_json(*args: str) -> list:
    done = subprocess.run(CLI + list(args) + ["--json"], capture_output=True, text=True, timeout=WAIT_S)
    assert done.returncode == 0, done.stderr
    return [json.loads(line) for line in done.stdout.splitlines()]


def test_the_tree_at_any_tick_is_the_rebuild_of_log_at_tick(runs):
    records = cli_json("log", str(runs / "night"), "--trial", "2")
    tick = records[len(records) // 2]["tick"]
    (expected,) = cli_json("log", str(runs / "night"), "--at-tick", str(tick))
    page = client(runs).get("/run/night/tree", params={"tick": tick})
    assert page.status_code == 200 and f"at tick {tick}" in page.text
    shown = dict(re.findall(r"data-path='([^']+)' data-status='([A-Z]+)'", page.text))
    assert shown == {n["path"]: n["status"] for n in expected["nodes"]}
    assert client(runs).get("/run/night/tree", params={"trial": 2}).status_code == 200
    assert client(runs).get("/run/night/tree", params={"tick": 10**9}).status_code == 404
    assert client(runs).get("/run/night/tree", params={"tick": "x"}).status_code == 404


def test_the_log_page_applies_the_filters_of_paperbot_log(runs):
    expected = subprocess.run(
        CLI + ["log", str(runs / "night"), "--failures"], capture_output=True, text=True, timeout=WAIT_S
    ).stdout.splitlines()
    assert expected, "the run with faults has failures to show"
    page = client(runs).get("/run/night/log", params={"failures": "1"})
    assert page.status_code == 200 and f"{len(expected)} matching lines" in page.text
    for line in expected:
        assert html.escape(line) in page.text
    by_trial = client(runs).get(
        "/run/night/log", params={"trial": "1", "node": "*fold*", "status": "SUCCESS"}
    )
    assert (
        by_trial.status_code == 200
        and "fold_left_wing" in by_trial.text
        and "trial    2" not in by_trial.text
    )
    assert client(runs).get("/run/night/log", params={"status": "SLEEPING"}).status_code == 400


def test_the_report_figures_and_the_latest_trials_images_are_on_the_page(runs):
    drawn = subprocess.run(
        CLI + ["report", str(runs / "night"), "--out", str(runs / "night" / "report")],
        capture_output=True,
        text=True,
        timeout=WAIT_S,
    )
    assert drawn.returncode == 0, drawn.stderr
    app = client(runs)
    page = app.get("/run/night").text
    assert "<img src='/run/night/files/report/reward.png'" in page
    assert "<img src='/run/night/files/trials/0003/landing_near.jpg'" in page  # the latest trial's
    figure = app.get("/run/night/files/report/reward.png")
    assert figure.status_code == 200 and figure.headers["content-type"] == "image/png"


def test_a_run_that_cannot_be_read_is_a_row_with_its_reason_not_an_error(runs, tmp_path):
    broken = tmp_path / "runs"
    (broken / "bad").mkdir(parents=True)
    (broken / "bad" / "run.json").write_text("{not json")
    page = client(broken).get("/")
    assert page.status_code == 200 and "unreadable" in page.text and "run.json" in page.text


def test_a_run_whose_files_cannot_be_read_is_a_page_with_the_reason(runs, tmp_path):
    broken = tmp_path / "runs"
    shutil.copytree(runs / "night", broken / "torn")
    (broken / "torn" / "tree.xml").write_text("<root><BehaviorTree ID='x'><Sequence")
    (broken / "torn" / "ticks.jsonl").write_bytes(b'{"event": "status", "tick": 5, "no')  # torn by a kill
    page = client(broken).get("/run/torn")
    assert page.status_code == 200 and "3 of 3</b>" in page.text and "No tree to show" in page.text
    (broken / "torn" / "run.json").write_text('{"task": "airplane"}')
    page = client(broken).get("/run/torn")
    assert page.status_code == 200 and "unreadable" in page.text and "field" in page.text


def test_the_dashboard_reads_a_read_only_run_directory(runs, tmp_path):
    mount_point = tmp_path / "ro"
    mount_point.mkdir()
    bound = subprocess.run(["mount", "--bind", str(runs), str(mount_point)], capture_output=True, text=True)
    if bound.returncode != 0:
        unavailable(f"cannot bind-mount a read-only copy (needs root): {bound.stderr.strip()}")
    try:
        subprocess.run(["mount", "-o", "remount,ro,bind", str(mount_point)], check=True, capture_output=True)
        with pytest.raises(OSError):
            (mount_point / "probe").write_text("x")
        app = client(mount_point)
        assert app.get("/").status_code == 200
        page = app.get("/run/night").text
        assert "3 of 3</b>" in page and "<svg id='reward-chart'" in page
        assert app.get("/run/night/files/trials/0001/landing_near.jpg").status_code == 200
    finally:
        subprocess.run(["umount", "-l", str(mount_point)], capture_output=True)


# -- the file guard -------------------------------------------------------------------------------------


def test_only_files_inside_the_run_directory_are_served(runs, tmp_path):
    # the links go into a copy: the module's run is shared, and a link loop in it would break a copy of it
    shared = runs
    runs = tmp_path / "runs"
    shutil.copytree(shared / "night", runs / "night")
    run = runs / "night"
    secret = tmp_path / "secret.txt"
    secret.write_text("not the run's")
    (run / "out_link").symlink_to(secret)
    (run / "in_link").symlink_to(run / "run.json")
    (run / "loop").symlink_to(run / "loop")
    assert inside(run, "run.json") == (run / "run.json").resolve()
    assert inside(run, "in_link") == (run / "run.json").resolve()  # a link that stays inside
    for refused in (
        "../secret.txt",
        "trials/../../secret.txt",
        "trials/..",
        str(secret),
        "/etc/passwd",
        "out_link",
        "loop",
        "trials",
        "trials//0001",
        "missing.txt",
        "a\\..\\b",
        "",
    ):
        assert inside(run, refused) is None, refused
    app = client(runs)
    assert app.get("/run/night/files/run.json").json()["task"] == "airplane"
    for path in (
        "%2e%2e/%2e%2e/etc/passwd",
        "%2E%2E%2Fsecret.txt",
        "out_link",
        "%2Fetc%2Fpasswd",
        "/etc/passwd",
    ):
        answer = app.get(f"/run/night/files/{path}")
        assert answer.status_code == 404 and "not the run's" not in answer.text, path
    assert app.get("/run/elsewhere/files/run.json").status_code == 404


# -- the token and who may press the buttons --------------------------------------------------------


def test_the_token_is_made_once_kept_0600_and_read_again(tmp_path):
    made = load_or_make(tmp_path)
    assert made.made and made.path == tmp_path / TOKEN_FILE and len(made.value) >= 32
    assert stat.S_IMODE(os.stat(made.path).st_mode) == 0o600
    made.path.chmod(0o644)  # restored from a backup that lost its mode
    again = load_or_make(tmp_path)
    assert not again.made and again.value == made.value
    assert stat.S_IMODE(os.stat(made.path).st_mode) == 0o600
    assert again.matches(made.value) and not again.matches(made.value[:-1] + "x") and not again.matches(None)


def test_serve_refuses_a_folder_that_is_not_there(tmp_path):
    done = subprocess.run(
        CLI + ["serve", str(tmp_path / "nowhere")], capture_output=True, text=True, timeout=WAIT_S
    )
    assert done.returncode == 2 and "nowhere: no such directory" in done.stderr
    assert not (tmp_path / "nowhere").exists()


def test_the_token_is_kept_in_the_runs_folder_also_when_serve_is_given_a_run(tmp_path):
    from cell.runtime.web.serve import token_folder

    assert token_folder([tmp_path]) == tmp_path
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "run.json").write_text("{}")
    assert token_folder([tmp_path / "r"]) == tmp_path  # a run named itself: its folder keeps the token


def test_without_the_token_a_client_on_the_network_sees_the_pages_read_only(runs):
    outsider = client(runs, who=OUTSIDER, bind="0.0.0.0")
    page = outsider.get("/run/night")
    assert page.status_code == 200 and "3 of 3</b>" in page.text
    assert (
        "stop-after-trial" not in page.text and token_of(runs) not in page.text and "Read-only" in page.text
    )
    for form in ({}, {"after_trial": "1"}, {"token": "guess"}):
        assert outsider.post("/run/night/stop", data=form).status_code == 403
    with_token = outsider.get("/run/night", params={"token": token_of(runs)})
    assert "stop-after-trial" in with_token.text


def test_every_control_needs_the_token_in_the_form_or_header_not_a_cookie(runs):
    local = client(runs)
    page = local.get("/run/night").text
    assert "id='stop-after-trial'" in page and token_of(runs) in page  # loopback: the form carries it
    assert local.post("/run/night/stop", data={"after_trial": "1"}).status_code == 403
    local.cookies.set("token", token_of(runs))
    assert local.post("/run/night/stop", data={"after_trial": "1"}).status_code == 403
    local.cookies.clear()
    # with the token the stop is asked for; a finished run has nothing to stop
    answer = local.post(
        "/run/night/stop",
        data={"after_trial": "1"},
        headers={"x-paperbot-token": token_of(runs), "accept": "application/json"},
    )
    assert answer.status_code == 409 and "not running" in answer.json()["error"]
    answer = local.post("/run/night/stop", data={"token": token_of(runs)}, follow_redirects=False)
    assert answer.status_code == 303 and "refused" in answer.headers["location"]
    assert not (runs / "night" / "stop_after_trial").exists()


def test_a_loopback_dashboard_answers_only_to_loopback_host_names(runs):
    local = client(runs)
    assert local.get("/", headers={"host": "127.0.0.1:8765"}).status_code == 200
    assert local.get("/", headers={"host": "localhost:8765"}).status_code == 200
    assert local.get("/", headers={"host": "attacker.example:8765"}).status_code == 400


def test_pages_share_one_reading_per_change_and_reading_takes_at_most_its_share_of_the_time(tmp_path):
    from cell.runtime.web.stream import READ_SHARE, SharedViews

    now, reads = [100.0], []

    def read(path):
        reads.append(path)
        now[0] += 2.0  # a reading that takes 2 s
        return f"view {len(reads)}"

    views = SharedViews(read=read, clock=lambda: now[0])
    first = views.get(tmp_path, ("a",))
    assert views.get(tmp_path, ("a",)) is first and len(reads) == 1  # a second page of the same change
    now[0] += 2.0 / READ_SHARE - 1.0
    assert views.get(tmp_path, ("b",)) is first, "read again too soon after a 2 s reading"
    now[0] += 1.0
    fresh = views.get(tmp_path, ("b",))
    assert fresh.mark == ("b",) and fresh.view == "view 2" and len(reads) == 2


# -- live: a real run, a real server ------------------------------------------------------------------


def events(response: httpx.Response):
    """The ``update`` events of a server-sent event stream, parsed."""
    kind = None
    for line in response.iter_lines():
        if line.startswith("event: "):
            kind = line.removeprefix("event: ")
        elif line.startswith("data: ") and kind == "update":
            yield json.loads(line.removeprefix("data: "))


def test_the_stream_follows_a_running_run_and_its_page_stops_it_after_the_trial(tmp_path):
    runs = tmp_path / "runs"
    runs.mkdir()
    run_dir = runs / "live"
    with killed_if_left(start_run(run_dir, trials=3)) as proc:
        tick_log_line(run_dir, proc, event="run_started")
        with dashboard(runs, HOST) as (base, token):
            seen = []
            with httpx.stream("GET", f"{base}/run/live/events", timeout=WAIT_S) as response:
                assert response.headers["content-type"].startswith("text/event-stream")
                for update in events(response):
                    seen.append(update["status"])
                    if update["status"]["trials_completed"] != seen[0]["trials_completed"]:
                        break
            assert seen[-1]["trials_completed"] > seen[0]["trials_completed"]
            assert {s["state"] for s in seen} == {"running"}
            assert (
                "<svg id='reward-chart'" in update["html"]["chart"] and "on-branch" in update["html"]["tree"]
            )
            before = status_of(run_dir)
            answer = httpx.post(
                f"{base}/run/live/stop",
                data={"token": token, "after_trial": "1"},
                headers={"accept": "application/json"},
                timeout=WAIT_S,
            )
            assert answer.status_code == 200, answer.text
            proc.communicate(timeout=WAIT_S)
    assert proc.returncode == 130
    after = status_of(run_dir)
    assert (
        after["state"] == "paused"
        and "after the trial" in after["reason"]
        and "arms parked" in after["reason"]
    )
    assert after["trial_in_progress"] is None, "the trial in progress was recorded before the stop"
    done_before = before["trials_completed"] + before["trials_failed"]
    assert after["trials_completed"] + after["trials_failed"] >= done_before + (
        1 if before["trial_in_progress"] else 0
    )
    assert not (run_dir / "stop_after_trial").exists()


def test_paperbot_stop_after_trial_then_resume_completes(tmp_path):
    run_dir = tmp_path / "run"
    with killed_if_left(start_run(run_dir, trials=3)) as proc:
        line = tick_log_line(run_dir, proc, trial=2, behaviour="LoadPaper", to="RUNNING")
        stopped = subprocess.run(
            CLI + ["stop", str(run_dir), "--after-trial"], capture_output=True, text=True, timeout=WAIT_S
        )
        assert stopped.returncode == 0, stopped.stderr
        assert f"process {proc.pid}" in stopped.stdout
        proc.communicate(timeout=WAIT_S)
    assert proc.returncode == 130
    status = status_of(run_dir)
    assert status["state"] == "paused" and "after the trial" in status["reason"]
    assert status["trials_completed"] + status["trials_failed"] == 2 and status["trial_in_progress"] is None
    lines = [json.loads(raw) for raw in (run_dir / "ticks.jsonl").read_text().splitlines()]
    request = next(r for r in lines if r["event"] == "stop_after_trial")
    assert request["trial"] == 2 and request["tick"] >= line["tick"]
    refused = subprocess.run(CLI + ["stop", str(run_dir)], capture_output=True, text=True, timeout=WAIT_S)
    assert refused.returncode == 2 and "not running" in refused.stderr
    resumed = subprocess.run(
        CLI + ["resume", str(run_dir), "--quiet"], capture_output=True, text=True, timeout=WAIT_S
    )
    assert resumed.returncode == 0, resumed.stderr
    assert status_of(run_dir)["state"] == "completed" and status_of(run_dir)["trials_completed"] == 3


def test_paperbot_stop_finishes_the_running_skill_parks_and_pauses(tmp_path):
    run_dir = tmp_path / "run"
    with killed_if_left(start_run(run_dir, trials=3)) as proc:
        tick_log_line(run_dir, proc, trial=2, behaviour="LoadPaper", to="RUNNING")
        stopped = subprocess.run(CLI + ["stop", str(run_dir)], capture_output=True, text=True, timeout=WAIT_S)
        assert stopped.returncode == 0 and "SIGINT" in stopped.stdout, stopped.stderr
        proc.communicate(timeout=WAIT_S)
    assert proc.returncode == 130
    status = status_of(run_dir)
    assert status["state"] == "paused" and "SIGINT" in status["reason"] and "arms parked" in status["reason"]
    assert status["trial_in_progress"] is not None, "a plain stop does not wait for the trial"


def test_a_study_runs_page_shows_every_cell_side_by_side():
    from cell.runtime.web import render

    status = {
        "study": {
            "name": "lab",
            "cell": "west",
            "cells": [
                {
                    "cell": "west",
                    "completed": 4,
                    "failed": 1,
                    "trial_in_progress": 9,
                    "host": "a",
                    "run_dir": "r",
                },
                {
                    "cell": "east",
                    "completed": 3,
                    "failed": 0,
                    "trial_in_progress": None,
                    "host": "b",
                    "run_dir": "r",
                },
            ],
        }
    }
    trials = [
        {"trial": 8, "state": "completed", "cell": "east", "design": {"release_deg": 20.0}},
        {
            "trial": 9,
            "state": "building",
            "cell": "west",
            "design": {"left_fold_mm": 95.5, "release_deg": 30.0},
        },
    ]
    shown = render.study(status, trials)
    assert "study lab" in shown and "cell west" in shown
    # each cell's share of the 7 completed trials, and the design the cell is building
    assert (
        "<td>west</td><td>4</td><td>1</td><td>57%</td><td>9 (building)</td>"
        "<td>left_fold_mm 95.5, release_deg 30</td><td>a</td>"
    ) in shown
    assert "<td>east</td><td>3</td><td>0</td><td>43%</td><td>-</td><td>-</td><td>b</td>" in shown
    assert render.study({"study": None}) == ""


def test_the_tree_picture_draws_every_node_coloured_by_status_and_the_running_branch_in_bold():
    from cell.runtime.tree_at_tick import NodeState
    from cell.runtime.web import render

    leaf_done = NodeState("root.steps.fold", "fold", "Fold", status="SUCCESS")
    leaf_now = NodeState("root.steps.throw", "throw", "Throw", status="RUNNING")
    leaf_later = NodeState("root.steps.measure", "measure", "MeasureLanding")
    steps = NodeState("root.steps", "steps", "Sequence", [leaf_done, leaf_now, leaf_later], status="RUNNING")
    failed = NodeState("root.recover", "recover", "Sequence", status="FAILURE")
    root = NodeState("root", "root", "Fallback", [steps, failed], status="RUNNING")
    svg = render.tree_picture(root, ["root", "root.steps", "root.steps.throw"])
    boxes = re.findall(
        r"<g data-path='([^']+)' data-status='([A-Z]+)'>.*?<rect [^>]*fill='([^']+)' ([^/]*)/>", svg
    )
    assert [(path, status) for path, status, _, _ in boxes] == [
        ("root", "RUNNING"),
        ("root.steps", "RUNNING"),
        ("root.steps.fold", "SUCCESS"),
        ("root.steps.throw", "RUNNING"),
        ("root.steps.measure", "INVALID"),
        ("root.recover", "FAILURE"),
    ]  # depth first, one row each
    assert all(fill == render.STATUS_FILL[status] for _, status, fill, _ in boxes)
    bold = {path for path, _, _, outline in boxes if "stroke-width='2'" in outline}
    assert bold == {"root", "root.steps", "root.steps.throw"}
    assert svg.count("<path ") == 5  # every node but the root joined to its parent
    assert "throw (Throw)" in svg and "<title>root.recover: FAILURE</title>" in svg
