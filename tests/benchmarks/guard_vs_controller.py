"""The safety guard against the xArm controller: does the guard refuse every motion the controller would?

For each example cell file (``cell/examples/*.yaml``) and each design space its task ships
(``airplane5`` and ``airplane3`` on the airplane cells, ``gripper4`` on the gripper cell), it draws
``--designs`` random feasible designs (seeded) and, for each, builds the trial's skills against the
cell the factory builds from the file (nothing is connected) and asks each skill for its motion
script (``DeviceSkill.plan()``, the skills' own planning code). Every arm's motions of a skill are
then judged twice, from the joints the previous motion left:

- by the safety guard (``GuardedArm.first_refusal``, what ``check_motion_script`` asks before a
  skill's first step), and
- by the controller's own planner, in process (``cell.emulators.xarm.motion``: ``plan_line`` for a
  linear move, ``plan_joint`` for homing and the swing, with the targets the driver sends), which
  refuses a motion with controller error 21, 23 or 24 as the emulated controller does.

A motion is counted once it is judged by both: every motion before the first refusal of either,
and the refused one. ``guard-pass & controller-refuse`` must be 0; ``guard-refuse &
controller-accept`` are the guard's false refusals against the controller (each printed with its
reason, up to ``--show``). A trial stops at its first refusal (the tree's recovery parks the arms)
and the next design starts from the park configurations; the run starts with the arms at the
controller's power-on pose (all joints 0), homes them and clears the table, as the trees do.

The trial's skills, in the trees' order: airplane: DiscardSheet once at the start, then per design
Fold left, PressCrease left, Fold right, PressCrease right, AttachHolder, Throw, HomeArms;
gripper: DiscardCutSheet once, then PickSheet, PlaceOnFixture, GraspCorners, PullTest,
DiscardCutSheet, HomeArms (a gripper design changes only the cut, so its arm motions are the same
for every design). Judging a motion is deterministic: a motion met again from the same joints with
the same arm settings (a design-independent skill, or the second airplane cell file, whose arms
stand where the first's do) reuses the first verdict; the counts still count every design's
motions.

On the example layouts no design of the shipped spaces comes near a limit, so the campaign also
moves the arms: ``--layouts N`` more layouts per cell file, each arm's base shifted by up to
``--shift-mm`` in x and y and turned by up to ``--turn-deg`` (a lab that mounts its arms
elsewhere), with ``--layout-designs`` designs each. There lines cross joint limits, pass near
singularities and leave the boxes, and the guard must still refuse first every motion the
controller refuses. A layout whose park pose is out of reach is drawn again. A guard refusal the
controller would not make is counted by its limit: the workspace box and the margins are the
guard's own rules, which the controller does not check.

Run: ``python tests/benchmarks/guard_vs_controller.py [--designs 1000] [--layouts 10]
[--layout-designs 100] [--seed 0] [--jobs 2]``
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from cell.devices import xarm7_kinematics as kinematics  # noqa: E402
from cell.devices.safety import GuardedArm, Home, Motion, MoveTo, Swing  # noqa: E402
from cell.emulators.xarm.controller import MAX_JOINT_SPEED, MAX_TCP_SPEED, XArmController  # noqa: E402
from cell.emulators.xarm.motion import PlanningError, plan_joint, plan_line  # noqa: E402
from cell.factory import build_cell  # noqa: E402
from cell.tasks import load_cell_config  # noqa: E402
from optimizer import make_optimizer  # noqa: E402
from optimizer.spaces import get_space  # noqa: E402
from optimizer.stores.sqlite import TrialStore  # noqa: E402
from skills import (  # noqa: E402
    AttachHolder,
    DiscardCutSheet,
    DiscardSheet,
    Fold,
    GraspCorners,
    HomeArms,
    PickSheet,
    PlaceOnFixture,
    PressCrease,
    PullTest,
    Throw,
)
from skills.base import DeviceSkill  # noqa: E402
from skills.context import SkillContext  # noqa: E402
from skills.design_ports import Side  # noqa: E402
from tests.helpers import bind  # noqa: E402

EXAMPLES = Path(__file__).resolve().parents[2] / "cell" / "examples"
SPACES = {"airplane": ("airplane5", "airplane3"), "gripper": ("gripper4",)}
OUTCOMES = ("pass & accept", "refuse & refuse", "pass & refuse", "refuse & accept")


class Controller:
    """One arm's controller, reduced to its planner: the joints it is at and whether it takes a motion."""

    def __init__(self, guard: GuardedArm) -> None:
        """Plan ``guard``'s arm's motions the way its xArm driver sends them."""
        assert guard.mount is not None
        self.settings = xarm_settings_of(guard)
        self.mount = guard.mount
        self.park = guard.park
        self.model = XArmController()
        self.model.config.tcp_offset = [0.0, 0.0, guard.mount.tcp_offset_mm, 0.0, 0.0, 0.0]
        self.offset = np.eye(4)
        self.offset[2, 3] = guard.mount.tcp_offset_mm

    @property
    def joints_deg(self) -> list[float]:
        """Where the arm is (the guard's seed, as a real arm's joint reading is)."""
        return np.degrees(self.model.joints).tolist()

    def run(self, motion: Motion) -> str | None:
        """Plan ``motion`` from where the arm is and move there; the controller's refusal, or None."""
        start = self.model.joints.copy()
        s = self.settings
        try:
            if isinstance(motion, MoveTo):
                position, rpy = self.mount.to_base(motion.pose)
                target = np.eye(4)
                target[:3, :3] = kinematics.rpy_to_matrix(np.float32(rpy))  # the SDK sends float32
                target[:3, 3] = np.float32(position)
                speed = min(motion.speed_mm_s or s["speed_mm_s"], MAX_TCP_SPEED)
                acc = min(s["acceleration_mm_s2"], self.model.config.tcp_maxacc)
                plan = plan_line(start, self.model.tcp_matrix(start), target, self.offset, speed, acc)
            else:
                if isinstance(motion, Home):
                    goal = np.radians(np.float32(self.mount.park_joints(self.park)))
                    speed, acc = s["joint_speed_deg_s"], s["joint_acceleration_deg_s2"]
                else:
                    assert isinstance(motion, Swing)
                    swing = self.mount.swing
                    goal = start.copy()
                    goal[swing.joint - 1] += np.radians(swing.joint_travel_deg(swing.end_deg))
                    speed, acc = s["swing_speed_deg_s"], s["swing_acceleration_deg_s2"]
                speed = min(np.radians(speed), MAX_JOINT_SPEED)
                acc = min(np.radians(acc), self.model.config.joint_maxacc)
                plan = plan_joint(start, goal, speed, acc)
        except PlanningError as exc:
            return f"C{exc.code}: {exc}"
        if plan is not None:
            self.model.joints = plan.target.copy()
        return None

    def park_now(self) -> None:
        """Put the arm at its park configuration (where the recovery leaves it)."""
        self.model.joints = np.radians(self.mount.park_joints(self.park))


def xarm_settings_of(guard: GuardedArm) -> dict[str, float]:
    """The driver settings of the guarded xArm (speeds, accelerations) as a plain dict."""
    settings = guard.arm.settings  # XArmArm, or the world-coupled arm in front of it
    names = (
        "speed_mm_s",
        "acceleration_mm_s2",
        "joint_speed_deg_s",
        "joint_acceleration_deg_s2",
        "swing_speed_deg_s",
        "swing_acceleration_deg_s2",
    )
    return {name: float(getattr(settings, name)) for name in names}


@dataclass
class Tally:
    """Counts of one (cell file, space) campaign."""

    outcomes: Counter = field(default_factory=Counter)
    causes: Counter = field(default_factory=Counter)  # guard refusals, by kind of limit
    false_causes: Counter = field(default_factory=Counter)  # refusals the controller would not make
    false_refusals: list[str] = field(default_factory=list)
    misses: list[str] = field(default_factory=list)
    trials_stopped: int = 0
    designs: int = 0
    layouts_redrawn: int = 0  # moved layouts drawn again: a park pose out of reach
    seconds: float = 0.0


def _cause(refusal: str) -> str:
    for words, cause in (
        ("workspace", "workspace"),
        ("deg/s", "singularity (joint speed)"),
        ("would jump", "joint jump"),
        ("within", "joint-limit margin"),
        ("outside [", "joint limit"),
        ("out of reach", "out of reach"),
        ("did not converge", "no IK solution"),
        ("swing", "swing"),
    ):
        if words in refusal:
            return cause
    return "other"


class Campaign:
    """Judge skills' motion scripts by the guard and by the controller, arm by arm, from the joints they reached."""

    def __init__(self, guards: Sequence[GuardedArm], tally: Tally) -> None:
        """``guards`` are the cell's guarded arms; their seeds become the controllers' joints."""
        self.tally = tally
        self.controllers = {id(g): Controller(g) for g in guards}
        for guard in guards:
            guard._joints = _reader(self.controllers[id(guard)])  # the guard reads where the controller is
        self.verdicts: dict[tuple, tuple[tuple[int, str] | None, str | None, int | None, np.ndarray]] = {}

    def park(self) -> None:
        """Every arm at its park configuration."""
        for controller in self.controllers.values():
            controller.park_now()

    def judge(self, skill: DeviceSkill, label: str) -> bool:
        """Judge one skill's script; False when either side refused a motion of it."""
        per_arm: dict[int, tuple[GuardedArm, list[Motion]]] = {}
        for step in skill.plan():
            for arm, motion in step.motions:
                per_arm.setdefault(id(arm), (arm, []))[1].append(motion)  # type: ignore[arg-type]
        clean = True
        for arm, motions in per_arm.values():
            guard_refusal, controller_refusal, at = self._verdict(arm, motions)
            if guard_refusal is None and controller_refusal is None:
                self.tally.outcomes["pass & accept"] += len(motions)
                continue
            clean = False
            g = guard_refusal[0] if guard_refusal else len(motions)
            c = at if at is not None else len(motions)
            self.tally.outcomes["pass & accept"] += min(g, c)
            where = f"{label} {arm.name} motion {min(g, c) + 1}/{len(motions)}"
            if g == c:
                self.tally.outcomes["refuse & refuse"] += 1
            elif c < g:
                self.tally.outcomes["pass & refuse"] += 1
                self.tally.misses.append(f"{where}: controller {controller_refusal}")
            else:
                assert guard_refusal is not None
                self.tally.outcomes["refuse & accept"] += 1
                self.tally.false_refusals.append(f"{where}: {guard_refusal[1]}")
                self.tally.false_causes[_cause(guard_refusal[1])] += 1
            if guard_refusal is not None and g <= c:
                self.tally.causes[_cause(guard_refusal[1])] += 1
        return clean

    def _verdict(
        self, arm: GuardedArm, motions: list[Motion]
    ) -> tuple[tuple[int, str] | None, str | None, int | None]:
        controller = self.controllers[id(arm)]
        start = np.round(controller.model.joints, 9)
        key = (arm.workspace, arm.mount, arm.speed, arm.park, tuple(start), tuple(motions))
        if key not in self.verdicts:
            guard_refusal = arm.first_refusal(motions)
            controller_refusal, at = None, None
            for index, motion in enumerate(motions):
                controller_refusal = controller.run(motion)
                if controller_refusal is not None:
                    at = index
                    break
            self.verdicts[key] = (guard_refusal, controller_refusal, at, controller.model.joints.copy())
        guard_refusal, controller_refusal, at, end = self.verdicts[key]
        controller.model.joints = end.copy()
        return guard_refusal, controller_refusal, at


def _reader(controller: Controller) -> Callable[[], list[float]]:
    return lambda: controller.joints_deg


def _context(cell: object, space_name: str, work: Path) -> SkillContext:
    space = get_space(space_name)
    work.mkdir(parents=True, exist_ok=True)
    return SkillContext(
        cell=cell,  # type: ignore[arg-type]
        optimizer=make_optimizer("random", space, seed=0),
        space=space,
        space_name=space_name,
        store=TrialStore(work / f"{space_name}.sqlite"),
        trials_planned=1,
        inline_io=True,
    )


def _trial_skills(task: str, ctx: SkillContext, design: dict[str, float]) -> list[tuple[str, DeviceSkill]]:
    if task == "airplane":
        return [
            ("fold_left_wing", bind(Fold("fold_left_wing", ctx), side=Side.LEFT, design=design)),
            ("press_left_crease", bind(PressCrease("press_left_crease", ctx), side=Side.LEFT, design=design)),
            ("fold_right_wing", bind(Fold("fold_right_wing", ctx), side=Side.RIGHT, design=design)),
            (
                "press_right_crease",
                bind(PressCrease("press_right_crease", ctx), side=Side.RIGHT, design=design),
            ),
            ("attach_holder", AttachHolder("attach_holder", ctx)),
            ("throw_plane", bind(Throw("throw_plane", ctx), design=design)),
            ("park_arms_after", HomeArms("park_arms_after", ctx)),
        ]
    return [
        ("pick_sheet", PickSheet("pick_sheet", ctx)),
        ("place_on_fixture", PlaceOnFixture("place_on_fixture", ctx)),
        ("grasp_corners", GraspCorners("grasp_corners", ctx)),
        ("pull_test", PullTest("pull_test", ctx)),
        ("discard_sheet", DiscardCutSheet("discard_sheet", ctx)),
        ("park_arms_after", HomeArms("park_arms_after", ctx)),
    ]


def moved_layout(config: Any, rng: np.random.Generator, shift_mm: float, turn_deg: float) -> Any:
    """``config`` with each mounted arm's base shifted by up to ``shift_mm`` in x and y and turned by up to ``turn_deg``."""
    moved = {}
    for role in type(config.devices).model_fields:
        device = getattr(config.devices, role)
        base = getattr(device, "base", None)
        if base is None or getattr(device, "tool", None) is None:
            continue
        dx, dy = rng.uniform(-shift_mm, shift_mm, 2)
        yaw = (base[3] + rng.uniform(-turn_deg, turn_deg) + 180.0) % 360.0 - 180.0
        moved[role] = device.model_copy(update={"base": (base[0] + dx, base[1] + dy, base[2], yaw)})
    return config.model_copy(update={"devices": config.devices.model_copy(update=moved)})


def _parks_reachable(cell: Any) -> bool:
    try:
        for arm in cell.arms:
            arm.mount.park_joints(arm.park)
    except kinematics.Unreachable:
        return False
    return True


def campaign_on(
    config: Any, space_name: str, draws: np.ndarray, seed: int, work: Path, tally: Tally, verdicts: dict
) -> None:
    """Judge every design of ``draws`` on the cell ``config`` describes, into ``tally``."""
    import py_trees

    space = get_space(space_name)
    task = "gripper" if config.task == "gripper" else "airplane"
    cell = build_cell(config, seed=seed)
    ctx = _context(cell, space_name, work)
    campaign = Campaign(cell.arms, tally)  # type: ignore[arg-type]
    campaign.verdicts = verdicts
    for controller in campaign.controllers.values():
        controller.model.joints = np.zeros(7)  # power-on pose
    start = DiscardSheet("clear_table_at_start", ctx) if task == "airplane" else None
    start = start or DiscardCutSheet("clear_fixture_at_start", ctx)
    if not (campaign.judge(HomeArms("home_arms_at_start", ctx), "start") and campaign.judge(start, "start")):
        campaign.park()
    for z in draws:
        py_trees.blackboard.Blackboard.clear()
        design = space.as_dict(z)
        tally.designs += 1
        for label, skill in _trial_skills(task, ctx, design):
            if not campaign.judge(skill, f"{label} {design_text(design)}"):
                tally.trials_stopped += 1
                campaign.park()
                break
    ctx.close()


def run_space(
    cell_files: Sequence[Path],
    space_name: str,
    designs: int,
    seed: int,
    layouts: int = 0,
    layout_designs: int = 100,
    shift_mm: float = 250.0,
    turn_deg: float = 60.0,
) -> dict[str, Tally]:
    """The campaign of one space on each of ``cell_files`` and their moved layouts (one process: the verdicts are shared)."""
    tallies: dict[str, Tally] = {}
    verdicts: dict = {}
    space = get_space(space_name)
    rng = np.random.default_rng(seed)
    draws = space.sample(rng, designs)
    with tempfile.TemporaryDirectory() as work:
        for cell_file in cell_files:
            started = time.perf_counter()
            config = load_cell_config(cell_file)
            tally = tallies[cell_file.name] = Tally()
            campaign_on(config, space_name, draws, seed, Path(work) / cell_file.stem, tally, verdicts)
            tally.seconds = time.perf_counter() - started
            if not layouts:
                continue
            started = time.perf_counter()
            moved = tallies[f"{cell_file.name} moved x{layouts}"] = Tally()
            made = 0
            while made < layouts:
                layout = moved_layout(config, rng, shift_mm, turn_deg)
                if not _parks_reachable(build_cell(layout, seed=seed)):
                    moved.layouts_redrawn += 1
                    continue
                made += 1
                work_dir = Path(work) / f"{cell_file.stem}-moved-{made}"
                campaign_on(
                    layout, space_name, space.sample(rng, layout_designs), seed, work_dir, moved, verdicts
                )
            moved.seconds = time.perf_counter() - started
    return tallies


def design_text(design: dict[str, float]) -> str:
    """A design in one short bracket."""
    return "{" + ", ".join(f"{k}={v:.1f}" for k, v in design.items()) + "}"


def main(argv: Sequence[str] | None = None) -> int:
    """Run the campaign and print its counts; exit 1 when the guard passed a motion the controller refused."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--designs", type=int, default=40, help="random designs per space and cell file")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--jobs", type=int, default=2, help="processes (one space per process)")
    parser.add_argument("--show", type=int, default=5, help="false refusals and misses printed per campaign")
    parser.add_argument("--cells", nargs="*", type=Path, default=sorted(EXAMPLES.glob("*.yaml")))
    parser.add_argument("--layouts", type=int, default=0, help="moved layouts per cell file and space")
    parser.add_argument("--layout-designs", type=int, default=100, help="random designs per moved layout")
    parser.add_argument(
        "--shift-mm", type=float, default=250.0, help="a moved base shifts up to this in x and y"
    )
    parser.add_argument("--turn-deg", type=float, default=60.0, help="a moved base turns up to this")
    args = parser.parse_args(argv)
    by_space: dict[str, list[Path]] = {}
    for cell_file in args.cells:
        task = "gripper" if load_cell_config(cell_file).task == "gripper" else "airplane"
        for space_name in SPACES[task]:
            by_space.setdefault(space_name, []).append(cell_file)
    started = time.perf_counter()
    with ProcessPoolExecutor(max(1, args.jobs)) as pool:
        futures = {
            space_name: pool.submit(
                run_space,
                files,
                space_name,
                args.designs,
                args.seed,
                args.layouts,
                args.layout_designs,
                args.shift_mm,
                args.turn_deg,
            )
            for space_name, files in by_space.items()
        }
        results = {space_name: future.result() for space_name, future in futures.items()}
    print(
        f"guard vs controller: {args.designs} designs per space and cell file, seed {args.seed}, "
        f"{time.perf_counter() - started:.0f} s wall"
    )
    if args.layouts:
        print(
            f"moved x{args.layouts}: {args.layouts} layouts per file, bases shifted up to {args.shift_mm:g} mm "
            f"and turned up to {args.turn_deg:g} deg, {args.layout_designs} designs each"
        )
    header = f"{'cell file':<31} {'space':<10} {'designs':>7} {'motions':>8} " + " ".join(
        f"{o:>16}" for o in OUTCOMES
    )
    print(header + f" {'trials stopped':>15}")
    misses = 0
    for space_name, tallies in results.items():
        for cell_name, tally in tallies.items():
            counts = tally.outcomes
            total = sum(counts.values())
            print(
                f"{cell_name:<31} {space_name:<10} {tally.designs:>7} {total:>8} "
                + " ".join(f"{counts[o]:>16}" for o in OUTCOMES)
                + f" {tally.trials_stopped:>15}   ({tally.seconds:.0f} s)"
            )
            if tally.causes:
                print(f"{'':<8} guard refusals by limit: {dict(tally.causes.most_common())}")
            if tally.false_causes:
                print(
                    f"{'':<8} of them the controller would accept: {dict(tally.false_causes.most_common())}"
                )
            if tally.layouts_redrawn:
                print(f"{'':<8} layouts drawn again (a park pose out of reach): {tally.layouts_redrawn}")
            for line in tally.misses[: args.show]:
                print(f"{'':<8} MISS {line}")
            for line in tally.false_refusals[: args.show]:
                print(f"{'':<8} refused, the controller would accept: {line}")
            misses += counts["pass & refuse"]
    print(
        "(guard & controller: pass = sent and accepted; refuse = refused with C21/C23/C24 by the controller)"
    )
    return 1 if misses else 0


if __name__ == "__main__":
    raise SystemExit(main())
