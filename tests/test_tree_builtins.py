"""Tests of the BT.CPP built-in nodes on py_trees: statuses, attempt counts, and Timeout on a fake clock."""

import functools
from collections.abc import Iterable
from pathlib import Path

import py_trees
import pytest
from py_trees.common import Status

from trees import builtins
from trees.builtins import (
    BUILTIN_NODES,
    AlwaysFailure,
    AlwaysSuccess,
    Fallback,
    ForceFailure,
    ForceSuccess,
    Inverter,
    KeepRunningUntilFailure,
    ReactiveFallback,
    ReactiveSequence,
    Repeat,
    RetryUntilSuccessful,
    Sequence,
    Timeout,
)
from trees.loader import load_tree

S, F, R, INVALID = Status.SUCCESS, Status.FAILURE, Status.RUNNING, Status.INVALID


class Scripted(py_trees.behaviour.Behaviour):
    """Returns the next status of its script on each tick (then the last one forever)."""

    def __init__(self, name: str, statuses: Iterable[Status]) -> None:
        super().__init__(name=name)
        self.script = list(statuses)
        self.ticks = 0
        self.starts = 0
        self.terminated: list[Status] = []

    def initialise(self) -> None:
        self.starts += 1

    def update(self) -> Status:
        status = self.script[min(self.ticks, len(self.script) - 1)]
        self.ticks += 1
        return status

    def terminate(self, new_status: Status) -> None:
        self.terminated.append(new_status)


class FakeClock:
    def __init__(self) -> None:
        self.time = 100.0

    def now(self) -> float:
        return self.time

    def advance(self, seconds: float) -> None:
        self.time += seconds


class Context:
    def __init__(self) -> None:
        self.clock = FakeClock()


def run(node: py_trees.behaviour.Behaviour, ticks: int) -> list[Status]:
    statuses = []
    for _ in range(ticks):
        node.tick_once()
        statuses.append(node.status)
    return statuses


def run_to_end(node: py_trees.behaviour.Behaviour, limit: int = 100) -> tuple[Status, int]:
    for count in range(1, limit + 1):
        node.tick_once()
        if node.status != R:
            return node.status, count
    raise AssertionError(f"{node.name} still RUNNING after {limit} ticks")


# -- the table ----------------------------------------------------------------------------------


def test_builtin_names_and_py_trees_bases() -> None:
    assert set(BUILTIN_NODES) == {
        "Sequence",
        "ReactiveSequence",
        "Fallback",
        "ReactiveFallback",
        "RetryUntilSuccessful",
        "Repeat",
        "Timeout",
        "Inverter",
        "ForceSuccess",
        "ForceFailure",
        "KeepRunningUntilFailure",
        "AlwaysSuccess",
        "AlwaysFailure",
    }
    child = Scripted("child", [S])
    assert isinstance(RetryUntilSuccessful("r", child, num_attempts=2), py_trees.decorators.Retry)
    assert isinstance(Timeout("t", Scripted("c", [S]), msec=10), py_trees.decorators.Timeout)
    assert isinstance(ForceSuccess("f", Scripted("c", [S])), py_trees.decorators.FailureIsSuccess)
    assert isinstance(KeepRunningUntilFailure("k", Scripted("c", [S])), py_trees.decorators.SuccessIsRunning)
    assert Sequence("s").memory and not ReactiveSequence("s").memory
    assert isinstance(Fallback("f"), py_trees.composites.Selector) and Fallback("f").memory
    assert not ReactiveFallback("f").memory


def test_every_builtin_accepts_the_context_keyword() -> None:
    context = Context()
    for tag, cls in BUILTIN_NODES.items():
        make = functools.partial(cls, context=context)
        if issubclass(cls, py_trees.decorators.Decorator):
            parameters = {"Timeout": {"msec": 5}, "Repeat": {"num_cycles": 1}}
            parameters["RetryUntilSuccessful"] = {"num_attempts": 1}
            node = make(name=tag, child=Scripted("c", [S]), **parameters.get(tag, {}))
        elif issubclass(cls, py_trees.composites.Composite):
            node = make(name=tag, children=[Scripted("c", [S])])
        else:
            node = make(name=tag)
        assert node.name == tag


# -- RetryUntilSuccessful ------------------------------------------------------------------------


def test_retry_until_successful_tries_exactly_num_attempts_times() -> None:
    child = Scripted("fold", [F])
    retry = RetryUntilSuccessful("retry", child, num_attempts=3)
    assert run_to_end(retry) == (F, 3)
    assert (child.ticks, child.starts) == (3, 3)
    assert retry.feedback_message == "all 3 attempts failed"


def test_retry_until_successful_stops_at_the_first_success() -> None:
    child = Scripted("fold", [F, F, S])
    assert run_to_end(RetryUntilSuccessful("retry", child, num_attempts=3)) == (S, 3)
    assert child.ticks == 3
    late = Scripted("fold", [F, F, S])
    assert run_to_end(RetryUntilSuccessful("retry", late, num_attempts=2)) == (F, 2)
    assert late.ticks == 2


def test_retry_until_successful_waits_for_a_running_child_and_counts_afresh_each_run() -> None:
    child = Scripted("fold", [R, F, R, S])
    retry = RetryUntilSuccessful("retry", child, num_attempts=2)
    assert run(retry, 4) == [R, R, R, S]
    child.script, child.ticks = [F], 0
    assert run_to_end(retry) == (F, 2)


def test_retry_until_successful_minus_one_retries_forever() -> None:
    retry = RetryUntilSuccessful("retry", Scripted("fold", [F]), num_attempts=-1)
    assert set(run(retry, 50)) == {R}
    with pytest.raises(ValueError, match="num_attempts must be at least 1"):
        RetryUntilSuccessful("retry", Scripted("fold", [F]), num_attempts=0)


class KeptCounts(Context):
    """A :class:`builtins.RetryMemory` that keeps counts in a dict, as the run's context keeps them in its store."""

    def __init__(self, kept: dict[str, int] | None = None) -> None:
        super().__init__()
        self.kept = dict(kept or {})
        self.session_ending = False

    def recall_failures(self, node: str) -> int:
        return self.kept.pop(node, 0)

    def remember_failures(self, node: str, failures: int) -> None:
        self.kept[node] = failures


class StartsAttempt(Scripted):
    """Stands for the skills' BeginAttempt: a retry above it counts build attempts."""

    STARTS_ATTEMPT = True


def test_retry_until_successful_keeps_its_count_across_a_session_end() -> None:
    memory = KeptCounts()
    assert isinstance(memory, builtins.RetryMemory)
    child = StartsAttempt("build", [F, R])
    retry = RetryUntilSuccessful("build_attempts", child, num_attempts=3, context=memory)
    assert run(retry, 2) == [R, R] and memory.kept == {"build_attempts": 1}
    memory.session_ending = True  # Ctrl-C: the runner halts the tree; the count is kept for resume
    retry.stop(INVALID)
    assert memory.kept == {"build_attempts": 1}

    # the next session (a new tree, the same store) goes on from 1 failure: two more attempts, not three
    resumed = KeptCounts(memory.kept)
    again = RetryUntilSuccessful(
        "build_attempts", StartsAttempt("build", [F]), num_attempts=3, context=resumed
    )
    assert run_to_end(again) == (F, 2)
    assert again.feedback_message == "all 3 attempts failed"


def test_retry_until_successful_clears_its_count_when_done_or_halted_within_the_run() -> None:
    memory = KeptCounts()
    retry = RetryUntilSuccessful("load", StartsAttempt("feed", [F, S]), num_attempts=3, context=memory)
    assert run_to_end(retry) == (S, 2)
    assert memory.kept == {"load": 0}, "a finished retry leaves nothing to carry over"
    halted = RetryUntilSuccessful("load", StartsAttempt("feed", [F, R]), num_attempts=3, context=memory)
    run(halted, 2)
    assert memory.kept == {"load": 1}
    halted.stop(INVALID)  # its parent gave up on it: the next start counts afresh
    assert memory.kept == {"load": 0}
    assert run(halted, 1) == [R] and halted.failures == 0


def test_a_retry_inside_an_attempt_counts_afresh_each_session() -> None:
    """A resumed trial redoes its interrupted attempt from the start: the retries inside it too."""
    memory = KeptCounts({"measure_retry": 2})
    inner = RetryUntilSuccessful("measure_retry", Scripted("measure", [F, R]), num_attempts=3, context=memory)
    assert run(inner, 2) == [R, R] and inner.failures == 1
    assert memory.kept == {"measure_retry": 2}, "neither read nor written"


# -- Timeout ---------------------------------------------------------------------------------------


def test_timeout_fires_on_the_injected_clock_and_halts_the_child() -> None:
    context = Context()
    child = Scripted("slow_fold", [R])
    timeout = Timeout("fold_in_time", child, msec=500, context=context)
    assert run(timeout, 3) == [R, R, R]  # wall time passes, the injected clock does not
    context.clock.advance(0.4)
    assert run(timeout, 1) == [R]
    context.clock.advance(0.2)
    assert run(timeout, 1) == [F]
    assert child.ticks == 4  # not ticked again once its time was up
    assert child.terminated == [INVALID] and child.status == INVALID
    assert timeout.feedback_message == "timed out: 'slow_fold' still running after 0.600 s (limit 500 ms)"


def test_timeout_passes_through_a_child_that_finishes_in_time() -> None:
    context = Context()
    child = Scripted("quick", [R, S])
    timeout = Timeout("in_time", child, msec=500, context=context)
    assert run(timeout, 1) == [R]
    context.clock.advance(0.3)
    assert run(timeout, 1) == [S]
    assert child.terminated == [S]
    failing = Timeout("in_time", Scripted("fails", [F]), msec=500, context=context)
    assert run(failing, 1) == [F]


def test_timeout_restarts_its_timer_on_each_run() -> None:
    context = Context()
    child = Scripted("slow", [R])
    timeout = Timeout("t", child, msec=100, context=context)
    run(timeout, 1)
    context.clock.advance(0.1)
    assert run(timeout, 1) == [F]
    assert run(timeout, 1) == [R]  # a new run, a new timer
    context.clock.advance(0.05)
    assert run(timeout, 1) == [R]


def test_timeout_without_context_uses_the_monotonic_clock(monkeypatch: pytest.MonkeyPatch) -> None:
    now = [5.0]
    monkeypatch.setattr(builtins.time, "monotonic", lambda: now[0])
    timeout = Timeout("t", Scripted("slow", [R]), msec=1000)
    assert run(timeout, 1) == [R]
    now[0] += 1.0
    assert run(timeout, 1) == [F]


def test_timeout_needs_a_context_with_a_clock() -> None:
    with pytest.raises(TypeError, match="has no 'clock' with a now"):
        Timeout("t", Scripted("slow", [R]), msec=10, context=object())


def test_timeout_in_a_loaded_tree_runs_on_the_context_clock(tmp_path: Path) -> None:
    tree = tmp_path / "timeout.xml"
    tree.write_text(
        '<root BTCPP_format="4">\n'
        '  <BehaviorTree ID="Main">\n'
        '    <Timeout name="limit" msec="1500">\n'
        '      <KeepRunningUntilFailure name="forever">\n'
        '        <AlwaysSuccess name="tick"/>\n'
        "      </KeepRunningUntilFailure>\n"
        "    </Timeout>\n"
        "  </BehaviorTree>\n"
        "</root>\n"
    )
    context = Context()
    root = load_tree(tree, {}, context=context)
    assert run(root, 5) == [R] * 5
    context.clock.advance(1.5)
    assert run(root, 1) == [F]
    assert root.feedback_message == "timed out: 'limit.forever' still running after 1.500 s (limit 1500 ms)"


# -- the other decorators -------------------------------------------------------------------------


def test_keep_running_until_failure_restarts_a_succeeding_child() -> None:
    child = Scripted("press", [S, S, F])
    keep = KeepRunningUntilFailure("keep", child)
    assert run(keep, 3) == [R, R, F]
    assert child.starts == 3


@pytest.mark.parametrize(("child", "inverted"), [(S, F), (F, S), (R, R)])
def test_inverter(child: Status, inverted: Status) -> None:
    assert run(Inverter("not", Scripted("c", [child])), 1) == [inverted]


@pytest.mark.parametrize(("child", "forced"), [(S, S), (F, S), (R, R)])
def test_force_success(child: Status, forced: Status) -> None:
    assert run(ForceSuccess("ok", Scripted("c", [child])), 1) == [forced]


@pytest.mark.parametrize(("child", "forced"), [(S, F), (F, F), (R, R)])
def test_force_failure(child: Status, forced: Status) -> None:
    assert run(ForceFailure("no", Scripted("c", [child])), 1) == [forced]


def test_repeat_runs_a_succeeding_child_num_cycles_times() -> None:
    child = Scripted("throw", [S])
    assert run_to_end(Repeat("three_throws", child, num_cycles=3)) == (S, 3)
    assert child.starts == 3
    failing = Scripted("throw", [S, F])
    assert run_to_end(Repeat("three_throws", failing, num_cycles=3)) == (F, 2)


# -- controls and leaves -------------------------------------------------------------------------


def test_sequence_resumes_a_running_child_and_reactive_sequence_rechecks_from_the_start() -> None:
    guard, action = Scripted("guard", [S]), Scripted("action", [R, R, S])
    assert run(Sequence("seq", [guard, action]), 3) == [R, R, S]
    assert guard.ticks == 1
    guard, action = Scripted("guard", [S]), Scripted("action", [R, R, S])
    assert run(ReactiveSequence("seq", [guard, action]), 3) == [R, R, S]
    assert guard.ticks == 3


def test_reactive_sequence_halts_a_running_child_when_a_guard_fails() -> None:
    guard, action = Scripted("guard", [S, F]), Scripted("action", [R])
    assert run(ReactiveSequence("seq", [guard, action]), 2) == [R, F]
    assert action.terminated == [INVALID]


def test_fallback_tries_the_next_child_and_reactive_fallback_retries_the_first() -> None:
    first, second = Scripted("first", [F]), Scripted("second", [R, S])
    assert run(Fallback("fb", [first, second]), 2) == [R, S]
    assert first.ticks == 1
    first, second = Scripted("first", [F, S]), Scripted("second", [R])
    assert run(ReactiveFallback("fb", [first, second]), 2) == [R, S]
    assert second.terminated == [INVALID]


def test_always_success_and_always_failure() -> None:
    assert run(AlwaysSuccess("yes"), 1) == [S]
    assert run(AlwaysFailure("no"), 1) == [F]
