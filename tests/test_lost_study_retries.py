"""A study that stops answering mid-run: the runner parks, retries on its wall clock, and goes on.

The runner waits for a lost study with a growing delay (1 s, 2 s, 4 s... up to 30 s) on its wall
clock. Here that clock is a test's own (:class:`SteppingWallClock`): a sleep only moves it on, so
the delays are checked as the runner's own times of each try, and the test takes no wall time
for them. The store is the run's SQLite store with a study's failure played into it: the read
before an ask (``others_in_progress``) raises :class:`StudyConnectionError` once, and the
following reconnects fail a given number of times, as a server that is down for a while does.
"""

from __future__ import annotations

import json

from cell.factory import build_airplane_cell
from cell.runtime.runner import STORE_RETRY_FIRST_S, Runner
from cell.runtime.ticklog import TickLog
from cell.tasks import load_cell_config
from optimizer import make_optimizer
from optimizer.spaces import get_space
from optimizer.stores.postgres_connection import StudyConnectionError
from optimizer.stores.sqlite import TrialStore
from skills.context import SkillContext
from tests.helpers import SteppingWallClock
from trees.loader import load_tree
from trees.registry import TASK_TREES, skill_nodes


class StudyDownForAWhile(TrialStore):
    """The run's store, losing its study before the ask of ``lose_after`` completed trials."""

    def __init__(self, path, wall: SteppingWallClock, lose_after: int, failed_reconnects: int) -> None:
        super().__init__(path)
        self.wall, self.lose_after, self.failed_reconnects = wall, lose_after, failed_reconnects
        self.lost = False
        self.reconnect_times: list[float] = []

    def others_in_progress(self):
        if not self.lost and len(self.trials("completed")) >= self.lose_after:
            self.lost = True
            raise StudyConnectionError("the study's server closed the connection (played by the test)")
        return super().others_in_progress()

    def reconnect(self) -> None:
        self.reconnect_times.append(self.wall.now())
        if len(self.reconnect_times) <= self.failed_reconnects:
            raise StudyConnectionError("connection refused (played by the test)")
        self._db.close()
        TrialStore.__init__(self, self.path)  # the file opened again; this test's own state kept


def test_a_lost_study_is_retried_after_1_2_and_4_s_of_the_runners_clock_and_the_run_goes_on(tmp_path):
    wall = SteppingWallClock()
    store = StudyDownForAWhile(tmp_path / "trials.sqlite", wall, lose_after=1, failed_reconnects=2)
    cell, _world = build_airplane_cell(load_cell_config("sim"), seed=0)
    space = get_space("airplane5")
    ctx = SkillContext(cell, make_optimizer("random", space, seed=0), space, "airplane5", store, 3)
    root = load_tree(TASK_TREES["airplane"], skill_nodes(), context=ctx)
    log = TickLog(tmp_path / "ticks.jsonl", 0)
    ctx.cell.open()
    try:
        outcome = Runner(root, ctx, log, tick_period_s=0.1, wall=wall).run()
    finally:
        ctx.cell.close()
        ctx.thinker.shutdown(wait=True)
        ctx.close_workers(timeout=30.0)
        log.close()
    assert outcome.state == "completed", outcome.reason
    assert store.lost
    lost_at = store.reconnect_times[0] - STORE_RETRY_FIRST_S
    assert [round(t - lost_at, 6) for t in store.reconnect_times] == [1.0, 3.0, 7.0]
    events = [e for e in _events(tmp_path / "ticks.jsonl") if e["event"].startswith("store_")]
    assert [e["event"] for e in events] == ["store_lost", "store_wait", "store_still_lost", "store_back"]
    assert events[-1]["tries"] == 3
    assert len(store.trials("completed")) == 3  # the run went on from the store: nothing lost or run twice
    assert sorted(t.trial for t in store.trials()) == [1, 2, 3]


def _events(path):
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
