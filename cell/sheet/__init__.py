"""The sheet's geometry: where a design's folds and cuts lie on the paper, in millimetres.

One home for what the simulated physics, the skills, the cutter and the report all draw on:
:mod:`cell.sheet.airplane_folds` (fold corners, creases and the holder spot of the paper
airplane) and :mod:`cell.sheet.gripper_cuts` (the kirigami gripper's four cuts). Bottom layer:
numpy and the optimizer's design spaces only, so a device, a skill or the runtime may import it.
The design spaces themselves (parameters, bounds, feasible sets) stay in :mod:`optimizer`.
"""
