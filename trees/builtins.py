"""BehaviorTree.CPP v4 built-in nodes, with BT.CPP's names and parameters, running on py_trees.

Use this module when a tree file uses a BT.CPP control node (``Sequence``, ``Fallback``,
``RetryUntilSuccessful``, ``Timeout``...): :data:`BUILTIN_NODES` maps each BT.CPP tag to a
:class:`~py_trees.ports.PortsMixin` subclass of the matching py_trees composite, decorator or
behaviour. The loader puts these classes into the explicit ``node_registry`` it gives py_trees'
XML parser, which then builds them instead of falling back on its own lower-case tag handling
(``sequence``, ``retry``, ``timeout``: py_trees' names, parameters and wall clock, not BT.CPP's).

Mapping onto py_trees (each class documents its semantics in full):

- ``Sequence``: ``composites.Sequence(memory=True)``
- ``ReactiveSequence``: ``composites.Sequence(memory=False)``
- ``Fallback``: ``composites.Selector(memory=True)``
- ``ReactiveFallback``: ``composites.Selector(memory=False)``
- ``RetryUntilSuccessful num_attempts``: ``decorators.Retry(num_failures=num_attempts)``
- ``Repeat num_cycles``: ``decorators.Repeat(num_success=num_cycles)``
- ``Timeout msec``: ``decorators.Timeout``, timed on the context's clock
- ``Inverter``: ``decorators.Inverter``
- ``ForceSuccess``: ``decorators.FailureIsSuccess``
- ``ForceFailure``: ``decorators.SuccessIsFailure``
- ``KeepRunningUntilFailure``: ``decorators.SuccessIsRunning``
- ``AlwaysSuccess`` / ``AlwaysFailure``: ``behaviours.Success`` / ``behaviours.Failure``

One difference from BT.CPP holds for all looping decorators: BT.CPP re-ticks a child that
finished synchronously within the same tick, py_trees ticks it again on the next tick (the
decorator reports RUNNING in between). Counts and final statuses are the same; the number of
ticks a retry takes is not.

Every class takes the keyword ``context`` because the loader binds each registry entry with
``functools.partial(cls, context=ctx)``. Two classes use it. :class:`Timeout` reads the time
from ``context.clock.now()`` (seconds), so that a simulated cell on a simulated clock times out
in simulated time; with ``context=None`` it uses :func:`time.monotonic`.
:class:`RetryUntilSuccessful` keeps its count of failed attempts in the context when the context
is a :class:`RetryMemory` (the run's, which writes it to the trial store), so that a run killed
mid-trial and resumed does not grant a trial more attempts than the tree allows.

The parameters are constructor arguments, not ports: their values are fixed when the tree is
loaded (a ``{key}`` blackboard reference is not accepted for them). The loader type-checks them
against the constructor's annotations, then calls :meth:`validate_parameters` for range checks.
This module must keep real (not stringised) annotations, i.e. no ``from __future__ import
annotations``: py_trees converts XML text by the annotation objects it finds.
"""

import time
from collections.abc import Iterator, Mapping
from types import MappingProxyType
from typing import Any, ClassVar, Protocol, runtime_checkable

import py_trees
from py_trees.common import Status
from py_trees.ports import PortInformation, PortsMixin

__all__ = [
    "BUILTIN_NODES",
    "AlwaysFailure",
    "AlwaysSuccess",
    "Clock",
    "Fallback",
    "ForceFailure",
    "ForceSuccess",
    "Inverter",
    "KeepRunningUntilFailure",
    "ReactiveFallback",
    "ReactiveSequence",
    "Repeat",
    "RetryMemory",
    "RetryUntilSuccessful",
    "Sequence",
    "Timeout",
]

Behaviour = py_trees.behaviour.Behaviour


class Clock(Protocol):
    """Anything that tells the time in seconds (the cell's simulated clock, or the wall clock)."""

    def now(self) -> float:
        """Return the current time in seconds; only differences between readings matter."""
        ...


class _MonotonicClock:
    """The wall clock, for trees built without a context."""

    def now(self) -> float:
        return time.monotonic()


def clock_from_context(context: object | None) -> Clock:
    """Return ``context.clock``, or the monotonic wall clock when *context* is None.

    Raises:
        TypeError: if *context* is given but has no ``clock`` with a ``now()`` method (falling
            back to wall time there would silently break simulated runs).
    """
    if context is None:
        return _MonotonicClock()
    clock = getattr(context, "clock", None)
    if clock is None or not callable(getattr(clock, "now", None)):
        raise TypeError(f"the tree context {context!r} has no 'clock' with a now() method")
    return clock  # type: ignore[no-any-return]


@runtime_checkable
class RetryMemory(Protocol):
    """Where a :class:`RetryUntilSuccessful` keeps its failure count so that it outlives the process.

    Nodes are named by their full dotted name (unique in a loaded tree). ``recall_failures`` is
    asked when the node starts; it returns the count to start from (0 for a fresh start).
    ``remember_failures`` is told each change of the count, and 0 when the node has finished.
    """

    def recall_failures(self, node: str) -> int:
        """The failures to start from when ``node`` starts (non-zero only when it was cut off mid-way)."""
        ...

    def remember_failures(self, node: str, failures: int) -> None:
        """Keep ``failures`` as ``node``'s count (0: finished, nothing to carry over)."""
        ...

    @property
    def session_ending(self) -> bool:
        """Whether the tree is being halted because the session ends (a count must then be kept)."""
        ...


_CLOCK_TOLERANCE_S = 1e-9
"""Slack on the time limit, so that a simulated clock summing float steps (0.1 + 0.2...) meets it."""


def _loop_count_problem(name: str, value: Any) -> list[str]:
    """Explain why a BT.CPP loop count (N >= 1, or -1 for forever) is out of range."""
    if isinstance(value, int) and (value >= 1 or value == -1):
        return []
    return [f"{name} must be at least 1, or -1 to loop forever; got {value}"]


class _Builtin(PortsMixin, register=False):
    """Shared declarations of the built-ins: no ports, and an optional parameter check."""

    INPUT_PORTS: ClassVar[Mapping[str, PortInformation]] = MappingProxyType({})  # shared: read-only
    OUTPUT_PORTS: ClassVar[Mapping[str, PortInformation]] = MappingProxyType({})

    @classmethod
    def validate_parameters(cls, values: Mapping[str, Any]) -> list[str]:
        """Return a problem description for each out-of-range parameter value (none by default).

        Args:
            values: the node's parameters from the XML, already converted to their types.
        """
        return []


##############################################################################
# Controls
##############################################################################


class _Composite(_Builtin, register=False):
    """A BT.CPP control node: the py_trees composite it names as its second base, with or without memory.

    :attr:`MEMORY` is the one difference between a control node and its reactive twin: with
    memory a RUNNING child is resumed on the next tick; without it every tick starts again from
    the first child. This class gives them the constructor the loader calls (``name``,
    ``children`` and the keyword ``context``, which they do not use); a node without a name is
    called by its class, as BT.CPP calls it by its tag.
    """

    MEMORY: ClassVar[bool]

    def __init__(
        self,
        name: str | None = None,
        children: list[Behaviour] | None = None,
        *,
        context: object | None = None,
        behaviour_class_name: str | None = None,
    ) -> None:
        super().__init__(
            name=type(self).__name__ if name is None else name,
            memory=self.MEMORY,
            children=children,
            behaviour_class_name=behaviour_class_name,
        )


class Sequence(_Composite, py_trees.composites.Sequence, register=False):
    """BT.CPP ``Sequence``: tick children in order until one fails.

    A RUNNING child is resumed on the next tick without re-ticking the children before it; a
    FAILURE fails the sequence and the next run starts again at the first child. This is
    py_trees' sequence *with* memory.
    """

    MEMORY = True


class ReactiveSequence(_Composite, py_trees.composites.Sequence, register=False):
    """BT.CPP ``ReactiveSequence``: every tick re-checks all children from the first.

    Use it to guard a long action with conditions: if an earlier child fails while a later one
    is RUNNING, the later one is halted (INVALID). This is py_trees' sequence *without* memory.
    """

    MEMORY = False


class Fallback(_Composite, py_trees.composites.Selector, register=False):
    """BT.CPP ``Fallback``: tick children in order until one succeeds (how recovery is written).

    A RUNNING child is resumed on the next tick without re-trying the children that already
    failed. This is py_trees' selector *with* memory.
    """

    MEMORY = True


class ReactiveFallback(_Composite, py_trees.composites.Selector, register=False):
    """BT.CPP ``ReactiveFallback``: every tick re-tries the children from the first.

    If a higher-priority child succeeds or runs while a lower one is RUNNING, the lower one is
    halted (INVALID). This is py_trees' selector *without* memory.
    """

    MEMORY = False


##############################################################################
# Decorators
##############################################################################


class RetryUntilSuccessful(_Builtin, py_trees.decorators.Retry, register=False):
    """BT.CPP ``RetryUntilSuccessful num_attempts``: run the child up to N times until it succeeds.

    SUCCESS of the child is SUCCESS; its FAILURE starts another attempt (RUNNING) until
    ``num_attempts`` attempts have failed, then FAILURE. ``num_attempts=-1`` retries forever.
    py_trees' ``Retry(num_failures=N)`` already fails on the N-th failure, i.e. after exactly N
    attempts, so ``num_attempts`` maps onto ``num_failures`` one to one; only -1 needs handling.

    A retry that counts a trial's build attempts (its subtree holds a node that starts one: a
    class with ``STARTS_ATTEMPT = True``, the skills' ``BeginAttempt``) keeps its count in a
    :class:`RetryMemory` context, so that it survives the process: each failure is kept, a node
    cut off by a crash or a stop starts its next session from the kept count, and a node that
    finished (or was halted by its parent within the run) clears it. Retries inside an attempt
    do not carry counts: a resumed trial redoes the interrupted attempt from its start, and
    those retries with it. Without a memory (``tree check``, plain py_trees use) every retry
    counts in memory only, as py_trees' ``Retry`` does.
    """

    def __init__(
        self,
        name: str,
        child: Behaviour,
        num_attempts: int,
        *,
        context: object | None = None,
        behaviour_class_name: str | None = None,
    ) -> None:
        if _loop_count_problem("num_attempts", num_attempts):
            raise ValueError(_loop_count_problem("num_attempts", num_attempts)[0])
        super().__init__(
            name=name, child=child, num_failures=num_attempts, behaviour_class_name=behaviour_class_name
        )
        self.num_attempts = num_attempts
        self._context_memory = context if isinstance(context, RetryMemory) else None
        self._counts_attempts: bool | None = None  # known once the tree is built (see _memory)

    @property
    def _memory(self) -> RetryMemory | None:
        """The context's memory, for a retry whose subtree starts build attempts; else None."""
        if self._context_memory is None:
            return None
        if self._counts_attempts is None:
            self._counts_attempts = any(getattr(type(n), "STARTS_ATTEMPT", False) for n in self.iterate())
        return self._context_memory if self._counts_attempts else None

    def initialise(self) -> None:
        """Start counting from zero, or from the count a stopped session left for this node."""
        super().initialise()
        if self._memory is not None:
            self.failures = self._memory.recall_failures(self.name)

    def terminate(self, new_status: Status) -> None:
        """Clear the kept count once the node is done; keep it when the session's end halts it."""
        if self._memory is not None and self.failures > 0:
            if not (new_status == Status.INVALID and self._memory.session_ending):
                self._memory.remember_failures(self.name, 0)

    @classmethod
    def validate_parameters(cls, values: Mapping[str, Any]) -> list[str]:
        """Check that ``num_attempts`` is at least 1, or -1 (forever)."""
        return _loop_count_problem("num_attempts", values.get("num_attempts", 1))

    def update(self) -> Status:
        """Reflect SUCCESS and RUNNING; turn a FAILURE into another attempt while attempts remain."""
        limit = "unlimited" if self.num_attempts == -1 else str(self.num_attempts)
        attempt = self.failures + 1
        status = self.decorated.status
        if status == Status.SUCCESS:
            self.feedback_message = f"succeeded on attempt {attempt} of {limit}"
            return Status.SUCCESS
        if status == Status.RUNNING:
            self.feedback_message = f"attempt {attempt} of {limit} running"
            return Status.RUNNING
        self.failures += 1
        retrying = self.num_attempts == -1 or self.failures < self.num_attempts
        if self._memory is not None and retrying:
            self._memory.remember_failures(self.name, self.failures)  # the last failure ends the node
        if retrying:
            self.feedback_message = f"attempt {self.failures} of {limit} failed, retrying"
            return Status.RUNNING
        self.feedback_message = f"all {self.num_attempts} attempts failed"
        return Status.FAILURE


class Repeat(_Builtin, py_trees.decorators.Repeat, register=False):
    """BT.CPP ``Repeat num_cycles``: run a succeeding child N times, then SUCCESS.

    A FAILURE of the child stops the loop with FAILURE; ``num_cycles=-1`` repeats forever.
    Maps onto py_trees' ``Repeat(num_success=N)``.
    """

    def __init__(
        self,
        name: str,
        child: Behaviour,
        num_cycles: int,
        *,
        context: object | None = None,
        behaviour_class_name: str | None = None,
    ) -> None:
        if _loop_count_problem("num_cycles", num_cycles):
            raise ValueError(_loop_count_problem("num_cycles", num_cycles)[0])
        super().__init__(
            name=name, child=child, num_success=num_cycles, behaviour_class_name=behaviour_class_name
        )
        self.num_cycles = num_cycles

    @classmethod
    def validate_parameters(cls, values: Mapping[str, Any]) -> list[str]:
        """Check that ``num_cycles`` is at least 1, or -1 (forever)."""
        return _loop_count_problem("num_cycles", values.get("num_cycles", 1))


class Timeout(_Builtin, py_trees.decorators.Timeout, register=False):
    """BT.CPP ``Timeout msec``: halt the child and fail if it is still RUNNING after ``msec`` ms.

    The timer starts when the decorator is first ticked (the child is always ticked at least
    once) and runs on the clock of the tree context (see the module docstring), never on wall
    time when a context is given. Once the time is up, the running child is halted
    (``stop(INVALID)``, so its ``terminate(INVALID)`` stops the device) without being ticked
    again, and the decorator returns FAILURE with a feedback message naming the child and the
    elapsed time. A child that finishes in time passes its status through.
    """

    def __init__(
        self,
        name: str,
        child: Behaviour,
        msec: int,
        *,
        context: object | None = None,
        behaviour_class_name: str | None = None,
    ) -> None:
        if msec < 0:
            raise ValueError(f"msec must not be negative; got {msec}")
        super().__init__(
            name=name, child=child, duration=msec / 1000.0, behaviour_class_name=behaviour_class_name
        )
        self.msec = msec
        self.clock = clock_from_context(context)
        self.started_at = 0.0

    @classmethod
    def validate_parameters(cls, values: Mapping[str, Any]) -> list[str]:
        """Check that ``msec`` is not negative."""
        msec = values.get("msec", 0)
        return [] if msec >= 0 else [f"msec must not be negative; got {msec}"]

    def initialise(self) -> None:
        """Start the timer on the context's clock."""
        self.started_at = self.clock.now()
        self.feedback_message = ""

    def elapsed(self) -> float:
        """Seconds since the timer started."""
        return self.clock.now() - self.started_at

    def tick(self) -> Iterator[Behaviour]:
        """Like :meth:`Decorator.tick`, but a child whose time is up is halted instead of ticked."""
        self.logger.debug(f"{self.__class__.__name__}.tick()")
        if self.status != Status.RUNNING:
            self.initialise()
        elif self._expired():
            self._time_out()
            yield self
            return
        yield from self.decorated.tick()
        if self._expired():
            self._time_out()
        else:
            new_status = self.update()
            if new_status != Status.RUNNING:
                self.stop(new_status)
            self.status = new_status
        yield self

    def update(self) -> Status:
        """Reflect the child's status (the time limit is enforced in :meth:`tick`)."""
        elapsed = self.elapsed()
        if self.decorated.status == Status.RUNNING:
            self.feedback_message = f"'{self.decorated.name}' running, {self.duration - elapsed:.3f} s left"
        else:
            self.feedback_message = f"'{self.decorated.name}' finished after {elapsed:.3f} s"
        return self.decorated.status

    def _expired(self) -> bool:
        """Whether the child is still RUNNING at or past the time limit."""
        return (
            self.decorated.status == Status.RUNNING and self.elapsed() >= self.duration - _CLOCK_TOLERANCE_S
        )

    def _time_out(self) -> None:
        """Record why, then fail: Decorator.stop() halts the RUNNING child with INVALID."""
        self.feedback_message = (
            f"timed out: '{self.decorated.name}' still running after {self.elapsed():.3f} s "
            f"(limit {self.msec} ms)"
        )
        self.logger.debug(f"{self.__class__.__name__}: {self.feedback_message}")
        self.stop(Status.FAILURE)


class _SimpleDecorator(_Builtin, register=False):
    """A BT.CPP decorator without parameters: the py_trees decorator it is listed with, under BT.CPP's tag.

    Each one names that py_trees class as its second base; this class gives them the constructor
    the loader calls (``name``, ``child`` and the keyword ``context``, which they do not use).
    """

    def __init__(
        self,
        name: str,
        child: Behaviour,
        *,
        context: object | None = None,
        behaviour_class_name: str | None = None,
    ) -> None:
        super().__init__(name=name, child=child, behaviour_class_name=behaviour_class_name)


class Inverter(_SimpleDecorator, py_trees.decorators.Inverter, register=False):
    """BT.CPP ``Inverter``: SUCCESS becomes FAILURE and FAILURE becomes SUCCESS; RUNNING passes."""


class ForceSuccess(_SimpleDecorator, py_trees.decorators.FailureIsSuccess, register=False):
    """BT.CPP ``ForceSuccess``: a finished child is SUCCESS whatever it returned; RUNNING passes."""


class ForceFailure(_SimpleDecorator, py_trees.decorators.SuccessIsFailure, register=False):
    """BT.CPP ``ForceFailure``: a finished child is FAILURE whatever it returned; RUNNING passes."""


class KeepRunningUntilFailure(_SimpleDecorator, py_trees.decorators.SuccessIsRunning, register=False):
    """BT.CPP ``KeepRunningUntilFailure``: re-run a succeeding child; FAILURE ends it.

    The child's SUCCESS is reported as RUNNING and the child starts afresh on the next tick;
    its FAILURE is FAILURE.
    """


##############################################################################
# Leaves
##############################################################################


class AlwaysSuccess(_Builtin, py_trees.behaviours.Success, register=False):
    """BT.CPP ``AlwaysSuccess``: an action that succeeds at once."""

    BT_KIND = "Action"

    def __init__(
        self,
        name: str = "AlwaysSuccess",
        *,
        context: object | None = None,
        behaviour_class_name: str | None = None,
    ) -> None:
        super().__init__(name=name, behaviour_class_name=behaviour_class_name)


class AlwaysFailure(_Builtin, py_trees.behaviours.Failure, register=False):
    """BT.CPP ``AlwaysFailure``: an action that fails at once."""

    BT_KIND = "Action"

    def __init__(
        self,
        name: str = "AlwaysFailure",
        *,
        context: object | None = None,
        behaviour_class_name: str | None = None,
    ) -> None:
        super().__init__(name=name, behaviour_class_name=behaviour_class_name)


BUILTIN_NODES: dict[str, type] = {
    cls.__name__: cls
    for cls in (
        Sequence,
        ReactiveSequence,
        Fallback,
        ReactiveFallback,
        RetryUntilSuccessful,
        Repeat,
        Timeout,
        Inverter,
        ForceSuccess,
        ForceFailure,
        KeepRunningUntilFailure,
        AlwaysSuccess,
        AlwaysFailure,
    )
}
"""BT.CPP tag -> built-in node class, for the loader's node registry."""
