"""The kirigami gripper's pull test: grasp the corners, tare, pull while recording, measure the force.

As in the paper: two arms grasp opposite corners of the sheet on the fixture and pull apart at
10 mm/s for 30 mm (5 mm/s and 15 mm each) while the two load cells record 240 samples at 80 Hz;
the force is the peak of the paper's filtered traces (:func:`cell.signals.grip_force.grip_force`).

The traces a force was measured on are saved with the trial, ``RUN_DIR/trials/NNNN/force_traces.csv``
(columns ``t_s,left_n,right_n``, full float precision), so a run records what its rewards came
from and ``paperbot report`` can plot them.
"""

from __future__ import annotations

import os
from concurrent.futures import Future
from pathlib import Path
from typing import Any

import numpy as np
from py_trees.common import Status
from py_trees.ports import PortInformation

from cell.devices.cells import GripperCell
from cell.devices.handles import DeviceFault
from cell.devices.interfaces import Pose
from cell.devices.safety import MoveTo
from cell.devices.worker_thread import run_now
from cell.signals.grip_force import grip_force
from skills.base import DeviceSkill, Skill, Step, expect_held
from skills.cell_steps import above, moves

PULL_PER_ARM_MM = 15.0
PULL_SPEED_PER_ARM_MM_S = 5.0
N_SAMPLES = 240
TRACES_FILE = "force_traces.csv"
"""The pull test's traces in the trial's folder: a header ``t_s,left_n,right_n``, then one sample a row."""


def write_traces(folder: Path, t_s: Any, left_n: Any, right_n: Any) -> Path | None:
    """Write one pull test's traces to ``folder/force_traces.csv``; returns the path, or None if it cannot be written.

    Values are written with 17 significant digits, so that reading the file back gives the very
    floats that were measured (and :func:`grip_force` of them gives the stored reward). The file
    is written beside itself and renamed into place, so a kill never leaves half of one. A file
    that cannot be written (a full disk) is left out: the measurement itself is in the trial store.
    """
    columns = np.column_stack([np.asarray(c, dtype=float) for c in (t_s, left_n, right_n)])
    target = folder / TRACES_FILE
    partial = folder / (TRACES_FILE + ".tmp")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        np.savetxt(partial, columns, fmt="%.17g", delimiter=",", header="t_s,left_n,right_n", comments="")
        os.replace(partial, target)
    except OSError:
        partial.unlink(missing_ok=True)
        return None
    return target


def corner_poses(cell: GripperCell) -> tuple[Pose, Pose]:
    """Where the left and right arms grasp the sheet's pulled corners."""
    f, d = cell.fixture_pose, cell.corner_offset_mm
    return Pose(f.x - d, f.y, f.z), Pose(f.x + d, f.y, f.z)


class GraspCorners(DeviceSkill):
    """Both arms grasp the sheet's opposite corners on the pulling diagonal."""

    TASKS = frozenset({"gripper"})

    ACTION = "grasping the corners"

    def plan(self) -> list[Step]:
        """Open both, approach both corners, lower, close both."""
        cell = self.gripper_cell()
        left, right = cell.left_arm, cell.right_arm
        lc, rc = corner_poses(cell)
        return [
            Step("open both grippers", lambda: [left.set_gripper(False), right.set_gripper(False)]),
            moves("move above the corners", (left, above(lc), None), (right, above(rc), None)),
            moves("lower onto the corners", (left, lc, None), (right, rc, None)),
            Step(
                "close on the corners",
                lambda: [left.set_gripper(True), right.set_gripper(True)],
                expect_held("arms", "grasp_missed", "a gripper closed on no corner"),
            ),
        ]


class Tare(DeviceSkill):
    """Zero the load cells before a pull (a load-cell timeout re-tares and repeats)."""

    TASKS = frozenset({"gripper"})

    ACTION = "taring the load cells"

    def plan(self) -> list[Step]:
        """One step."""
        return [Step("tare both cells", self.gripper_cell().load_cells.tare)]


class PullTest(DeviceSkill):
    """Pull the corners apart at 10 mm/s for 30 mm while both load cells record 240 samples."""

    TASKS = frozenset({"gripper"})

    OUTPUT_PORTS = {"traces": PortInformation(dict, required=False, description="{t_s, left_n, right_n}")}
    ACTION = "pull test"

    def plan(self) -> list[Step]:
        """Back to the corners (a repeat starts there), then pull and record together, then let go."""
        cell = self.gripper_cell()
        left, right = cell.left_arm, cell.right_arm
        lc, rc = corner_poses(cell)
        lo, ro = Pose(lc.x - PULL_PER_ARM_MM, lc.y, lc.z), Pose(rc.x + PULL_PER_ARM_MM, rc.y, rc.z)
        self._traces: tuple[Any, ...] | None = None

        def recorded(results: list[Any]) -> DeviceFault | None:
            self._traces = results[0]
            return None

        return [
            moves("return to the corners", (left, lc, None), (right, rc, None)),
            Step(
                "pull apart and record",
                lambda: [
                    cell.load_cells.record(N_SAMPLES),
                    left.move_to(lo, PULL_SPEED_PER_ARM_MM_S),
                    right.move_to(ro, PULL_SPEED_PER_ARM_MM_S),
                ],
                recorded,
                motions=(
                    (left, MoveTo(lo, PULL_SPEED_PER_ARM_MM_S)),
                    (right, MoveTo(ro, PULL_SPEED_PER_ARM_MM_S)),
                ),
            ),
        ]

    def finish(self) -> None:
        """Write the traces."""
        assert self._traces is not None
        t, left, right = self._traces
        self._set_output(
            "traces", {"t_s": np.asarray(t), "left_n": np.asarray(left), "right_n": np.asarray(right)}
        )


class MeasureForce(Skill):
    """The paper's force from the recorded traces; committed to the trial store as the measurement.

    The traces are saved to the trial's folder first (:func:`write_traces`, when the run has an
    artifacts folder), so every measured trial has the traces its force came from; the file and
    the commit are written off the tick, one after the other.
    """

    TASKS = frozenset({"gripper"})

    INPUT_PORTS = {
        "traces": PortInformation(dict, required=True, description="the pull test's traces"),
        "trial": PortInformation(int, required=True, description="trial number"),
    }
    OUTPUT_PORTS = {"force_n": PortInformation(float, required=False, description="grip force, N")}

    def initialise(self) -> None:
        """Nothing saved or committed yet."""
        self._saving: Future[Any] | None = None
        self._commit: Future[Any] | None = None

    def update(self) -> Status:
        """Filter and take the peak; save the traces, then commit, both off the tick (RUNNING meanwhile)."""
        ctx = self.ctx
        traces = self.get_input("traces")
        trial = self.get_input("trial")
        force = grip_force(traces["left_n"], traces["right_n"])
        if self._saving is None:
            folder = ctx.artifacts_dir / f"{trial:04d}" if ctx.artifacts_dir is not None else None
            self._saving = (
                ctx.file_job(write_traces, folder, traces["t_s"], traces["left_n"], traces["right_n"])
                if folder is not None
                else run_now(lambda: None)
            )
        if self._commit is None and self._saving.done():
            self._saving.result()
            measurement = {
                "force_n": force.force_n,
                "left_n": force.left_n,
                "right_n": force.right_n,
                "at_s": force.time_s,
            }
            sim_time = ctx.sim_time
            self._commit = ctx.store_job(
                lambda store: store.mark_measured(trial, force.force_n, measurement, sim_time=sim_time)
            )
        if self._commit is None or not self._commit.done():
            self.feedback_message = f"grip force {force.force_n:.3f} N: saving the traces and committing"
            return Status.RUNNING
        self._commit.result()  # a store error is raised on the tick: the run ends or parks
        self._set_output("force_n", float(force.force_n))
        self.feedback_message = (
            f"grip force {force.force_n:.3f} N (left {force.left_n:.3f}, right {force.right_n:.3f})"
        )
        return Status.SUCCESS


class ReleaseCorners(DeviceSkill):
    """Both grippers let go of the sheet's corners."""

    TASKS = frozenset({"gripper"})

    ACTION = "releasing the corners"

    def plan(self) -> list[Step]:
        """Open both grippers."""
        cell = self.gripper_cell()
        return [Step("open both grippers", lambda: [arm.set_gripper(False) for arm in cell.arms])]
