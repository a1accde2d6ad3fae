"""Cut the trial's gripper design from a fresh sheet, and bring a failed cutter back (a failed cut takes a new sheet).

Before cutting, the pattern is saved with the trial, as SVG (the vector path in mm) and PNG
(what the paper's Cricut took), in ``RUN_DIR/trials/NNNN/``, so a run records exactly what was cut;
the files are written on the trial files' thread, and the cut starts once they are.
"""

from __future__ import annotations

from pathlib import Path

from cell.devices.handles import future_handle
from cell.sheet.cut_pattern import cut_paths, render_png, to_svg
from skills.base import DeviceSkill, Step, expect_held
from skills.design_ports import DESIGN_PORT


class Cut(DeviceSkill):
    """The cutter takes a fresh sheet and cuts the design's four cuts."""

    TASKS = frozenset({"gripper"})

    INPUT_PORTS = {"design": DESIGN_PORT}
    ACTION = "cutting"

    def plan(self) -> list[Step]:
        """The pattern saved (when the run keeps a trial folder), then the cut (design validated first)."""
        cell, ctx = self.gripper_cell(), self.ctx
        design = ctx.space.as_dict(ctx.space.validate(self.get_input("design")))
        cut = Step(
            "cut the pattern",
            lambda: cell.cutter.cut(design),
            expect_held(cell.cutter.name, "cut_failed", "nothing cut"),
        )
        if ctx.artifacts_dir is None or ctx.current_trial is None:
            return [cut]
        folder = ctx.artifacts_dir / f"{ctx.current_trial:04d}"
        save = Step(
            "save the cut pattern",
            lambda: future_handle("save the cut pattern", ctx.file_job(save_cut_pattern, folder, design)),
        )
        return [save, cut]


def save_cut_pattern(folder: Path, design: dict[str, float]) -> None:
    """Write ``cut.svg`` and ``cut.png`` of ``design`` into ``folder`` (a full disk raises OSError)."""
    folder.mkdir(parents=True, exist_ok=True)
    pattern = cut_paths(design)
    (folder / "cut.svg").write_text(to_svg(pattern))
    render_png(pattern, folder / "cut.png")


class RecoverCutter(DeviceSkill):
    """Bring the cutter back after a failed cut: out of an alarm lock or a stuck job, ready to cut.

    On a GRBL cutter this is a feed hold if moving, a soft reset, ``$X`` (or ``$H`` when it has
    homing switches) and a wait for ``Idle``; it fails (``cutter_locked``, ``cutter_timeout``)
    when the controller stays locked, so the tree stops cutting on a cutter that cannot cut.
    """

    TASKS = frozenset({"gripper"})

    ACTION = "recovering the cutter"

    def plan(self) -> list[Step]:
        """One step: the cutter's recovery."""
        cutter = self.gripper_cell().cutter
        return [Step("reset and unlock the cutter", cutter.recover)]
