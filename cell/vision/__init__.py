"""Seeing the runway: where a thrown plane came to rest, measured from ceiling camera frames.

- :mod:`cell.vision.runway`: the runway's floor frame, its ArUco floor markers, the cameras' views;
- :mod:`cell.vision.landing`: the OpenCV pipeline (background model, difference, threshold,
  morphology, blobs, a homography fitted on the markers, two views merged into one landing).

The same pipeline measures every landing, on real cameras and on the simulated cell's rendered
frames (:mod:`cell.sim.runway_render`).
"""
