"""Base classes of skills: py_trees behaviours with typed ports that never block the tick.

:class:`Skill` holds the run's :class:`~skills.context.SkillContext`. :class:`DeviceSkill` runs a
short *motion script*: a list of :class:`Step` objects, each starting one or more device
commands and checking their result. ``update()`` only polls the current step's handles and
returns RUNNING with a feedback message such as ``"fold left wing: 3/7 close gripper on corner
(100%)"``; ``terminate(INVALID)`` cancels what is still running, which halts the device.

Before the first step, every arm target of the script, and the path to it, is checked against the
arms' workspace, joint limits and singularity margin, on the motion checks' thread (the node is
RUNNING meanwhile); a script that would leave them fails with a ``safety`` fault naming the skill,
the step and the limit, and nothing of it is sent.

A failed command, or a check that finds the wrong result (the gripper closed on nothing), is a
*fault*: it is recorded with :meth:`SkillContext.record_fault` and the skill returns FAILURE so
that the tree's Retry and Fallback branches recover. A skill never turns a fault into a reward.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, ClassVar, TypeVar

import py_trees
from py_trees.common import Status
from py_trees.ports import PortInformation, PortsMixin

from cell.devices.cells import AirplaneCell, Cell, GripperCell
from cell.devices.handles import CommandHandle, DeviceFault, HandleState
from cell.devices.interfaces import Arm
from cell.devices.safety import Motion, check_motion_script
from cell.tasks import TASKS as ALL_TASKS
from skills.context import SkillContext

CellT = TypeVar("CellT", bound=Cell)

NO_PORTS: Mapping[str, PortInformation] = MappingProxyType({})
"""The ports of a skill that declares none: read-only, since every such skill class shares it."""


class Skill(PortsMixin, py_trees.behaviour.Behaviour):
    """A behaviour bound to a run context, with the ``INPUT_PORTS`` / ``OUTPUT_PORTS`` it declares.

    A skill without inputs or outputs leaves them out: both default to :data:`NO_PORTS`. A class
    with ports and an ``update`` is a concrete node, which py_trees registers under its class name;
    a base class of skills that has an ``update`` says ``register=False`` (see :class:`DeviceSkill`).
    """

    BT_KIND = "Action"
    DESCRIPTION = ""

    INPUT_PORTS: ClassVar[Mapping[str, PortInformation]] = NO_PORTS
    OUTPUT_PORTS: ClassVar[Mapping[str, PortInformation]] = NO_PORTS

    TASKS: ClassVar[frozenset[str]] = frozenset(ALL_TASKS)
    """The tasks whose cell this skill can drive (the bookkeeping skills serve every task)."""

    def __init__(self, name: str, context: SkillContext | None = None, **kwargs: Any) -> None:
        """Build the node; nothing here touches hardware, so a tree can be drawn offline."""
        super().__init__(name=name, **kwargs)
        self.context = context

    @property
    def ctx(self) -> SkillContext:
        """The run context; ticking a node built without one is a programming error."""
        if self.context is None:
            raise RuntimeError(f"node {self.name!r} was built without a run context and cannot be ticked")
        return self.context

    def airplane_cell(self) -> AirplaneCell:
        """The run's cell as the airplane cell; a clear error when the tree runs on another cell."""
        return self._cell_of(AirplaneCell, "airplane")

    def gripper_cell(self) -> GripperCell:
        """The run's cell as the gripper cell; a clear error when the tree runs on another cell."""
        return self._cell_of(GripperCell, "gripper")

    def _cell_of(self, kind: type[CellT], task: str) -> CellT:
        cell = self.ctx.cell
        if not isinstance(cell, kind):
            raise TypeError(f"{self.name}: this skill needs the {task} cell, not {type(cell).__name__}")
        return cell

    def fail_with(self, fault: DeviceFault) -> Status:
        """Record ``fault`` and report FAILURE with its message."""
        self.ctx.record_fault(fault, self.name)
        self.feedback_message = f"{fault.kind}: {fault}"
        return Status.FAILURE


@dataclass
class Step:
    """One step of a motion script.

    ``start`` issues the step's command(s); ``check`` looks at the results once all are done and
    returns a fault if they are wrong (e.g. the gripper holds nothing); ``after`` may record what
    the step achieved. ``motions`` declares the arm targets that ``start`` will send, so the
    whole script is checked against the arms' limits before its first step
    (:func:`cell.devices.safety.check_motion_script`); build motion steps with
    :func:`skills.cell_steps.move` and :func:`skills.cell_steps.moves`, which fill it in.

    ``when`` makes the step conditional: it is asked as the step's turn comes, and the step is
    skipped if it says False (e.g. what an earlier step's ``after`` found). The script checked
    before the first step holds the steps whose condition holds then; a step whose condition
    turns true later has its motions checked as it comes (:meth:`DeviceSkill.update`).
    """

    label: str
    start: Callable[[], CommandHandle | Sequence[CommandHandle]]
    check: Callable[[list[Any]], DeviceFault | None] | None = None
    after: Callable[[list[Any]], None] | None = None
    motions: Sequence[tuple[Arm, Motion]] = ()  #: what the step will make which arm do, for the safety check
    when: Callable[[], bool] | None = (
        None  #: run the step only if this says True as its turn comes (None: always)
    )

    def applies(self) -> bool:
        """Whether the step runs, as far as can be told now (its ``when``, or always)."""
        return self.when is None or self.when()


class DeviceSkill(Skill, register=False):
    """A skill that runs a motion script built by :meth:`plan` each time it starts."""

    ACTION: ClassVar[str] = "working"
    """What the skill does, the start of its feedback: ``"loading paper: 1/1 feed a blank sheet (40%)"``."""

    def action_label(self) -> str:
        """The label of this run's feedback, read as it starts: :attr:`ACTION`, or more from the ports (which wing)."""
        return self.ACTION

    def plan(self) -> list[Step]:
        """The steps for this run of the skill, from its ports and the cell (called in initialise)."""
        raise NotImplementedError

    def finish(self) -> None:
        """Called once every step has succeeded (e.g. to write output ports)."""

    def initialise(self) -> None:
        """Build the script and start checking all its motions, off the tick; nothing is sent until it passes."""
        self.action = self.action_label()
        self._steps = self.plan()
        self._index = 0
        self._steps_run = 0
        self._handles: list[CommandHandle] = []
        self._assumed_held: list[str] = []  # steps whose hold no sensor saw (see expect_held)
        script = [(step.label, step.motions) for step in self._steps if step.applies()]
        self._check: Future[str | None] | None = (
            self.ctx.check_job(check_motion_script, script) if any(motions for _, motions in script) else None
        )

    def _position(self) -> str:
        """``"k/n"``: the current step's number, of the steps run and those ahead whose condition holds now."""
        ahead = sum(1 for step in self._steps[self._index :] if step.applies())
        return f"{self._steps_run + 1}/{self._steps_run + ahead}"

    def _start_step(self) -> None:
        started = self._steps[self._index].start()
        self._handles = list(started) if isinstance(started, Sequence) else [started]

    def _step_needs_check(self) -> bool:
        """Start checking the step's motions on the checks worker if an arm has no verdict for them from where it is.

        The script's check (in :meth:`initialise`) chained each arm's joints through the script; an
        arm that is not where that chain put it (it stopped short, another skill moved it) needs its
        path sampled again, and that must not happen on the tick (:meth:`GuardedArm.knows`).
        """
        step = self._steps[self._index]
        per_arm: dict[int, tuple[Arm, list[Motion]]] = {}
        for arm, motion in step.motions:
            per_arm.setdefault(id(arm), (arm, []))[1].append(motion)
        unknown = [
            (arm, motions)
            for arm, motions in per_arm.values()
            if callable(getattr(arm, "knows", None)) and not arm.knows(motions)  # type: ignore[attr-defined]
        ]
        if not unknown:
            return False
        label = f"step {self._position()} '{step.label}'"

        def check() -> str | None:
            for arm, motions in unknown:
                refusal = arm.check(motions)  # type: ignore[attr-defined]
                if refusal:
                    return f"{label}: {arm.name}: {refusal}"
            return None

        self._check = self.ctx.check_job(check)
        return True

    def update(self) -> Status:
        """Poll the current step; move on when it is done; never waits."""
        if self._check is not None:
            if not self._check.done():
                self.feedback_message = f"{self.action}: checking the motion script"
                return Status.RUNNING
            refusal = self._check.result()
            if refusal:  # the script would take an arm out of bounds: send nothing
                return self.fail_with(DeviceFault("safety", self.name, refusal))
            self._check = None
        while self._index < len(self._steps):
            if not self._handles:
                if not self._steps[self._index].applies():
                    self._index += 1
                    continue
                if self._step_needs_check():
                    self.feedback_message = self._said(
                        f"{self.action}: checking step {self._steps_run + 1}'s motions"
                    )
                    return Status.RUNNING
                self._start_step()
            states = [h.poll() for h in self._handles]
            failed = next(
                (h for h, s in zip(self._handles, states, strict=True) if s is HandleState.FAILED), None
            )
            if failed is not None:
                for other in self._handles:
                    other.cancel()
                assert failed.fault is not None
                return self.fail_with(failed.fault)
            step = self._steps[self._index]
            if any(s is HandleState.PENDING for s in states):
                progress = min(h.progress for h in self._handles)
                self.feedback_message = self._said(
                    f"{self.action}: {self._position()} {step.label} ({progress:.0%})"
                )
                return Status.RUNNING
            if any(s is HandleState.CANCELLED for s in states):
                return self.fail_with(
                    DeviceFault("cancelled", "cell", f"{step.label}: command was cancelled")
                )
            results = [h.result for h in self._handles]
            fault = step.check(results) if step.check else None
            if fault is not None:
                return self.fail_with(fault)
            if isinstance(step.check, _HeldCheck) and step.check.assumed(results):
                self._assumed_held.append(step.label)
            if step.after is not None:
                step.after(results)
            self._index += 1
            self._steps_run += 1
            self._handles = []
        self.feedback_message = self._said(f"{self.action}: done")
        self.finish()
        return Status.SUCCESS

    def _said(self, message: str) -> str:
        """``message``, and, once a step's hold was let through unsensed, which steps' holds are assumed.

        E.g. ``folding left wing: 5/9 lift the corner over (40%) [close gripper on the corner:
        assumed held: no sensor]``: the arm could not feel the sheet (:func:`expect_held`), so the
        skill goes on as if it held it, and says so from then on; a later step finds a miss.
        """
        if not self._assumed_held:
            return message
        return f"{message} [{', '.join(self._assumed_held)}: assumed held: no sensor]"

    def terminate(self, new_status: Status) -> None:
        """On pre-emption (INVALID) cancel what is still running: the device halts."""
        if new_status == Status.INVALID:
            for handle in getattr(self, "_handles", []):
                handle.cancel()
            self._handles = []


@dataclass(frozen=True)
class _HeldCheck:
    """The check :func:`expect_held` makes: every result held, or unknown (None)."""

    device: str
    kind: str
    message: str

    def __call__(self, results: list[Any]) -> DeviceFault | None:
        """None when every result is True or None (cannot tell); a ``kind`` fault when one is False."""
        held = all(r is None or bool(r) for r in results)
        return None if held else DeviceFault(self.kind, self.device, self.message)

    @staticmethod
    def assumed(results: list[Any]) -> bool:
        """Whether a hold was let through that no sensor saw (a None result)."""
        return any(r is None for r in results)


def expect_held(device: str, kind: str, message: str) -> Callable[[list[Any]], DeviceFault | None]:
    """A check that the command's result is True (something is held), else a ``kind`` fault.

    A None result passes: the arm cannot feel what it closed on (a real xArm Gripper on a sheet of
    paper, :meth:`cell.devices.interfaces.Arm.set_gripper`), so the skill goes on as if it held it
    and its feedback says so from then on (``[close gripper on the corner: assumed held: no
    sensor]``); a miss shows later (no plane on the runway). False (closed onto nothing) fails.
    """
    return _HeldCheck(device, kind, message)
