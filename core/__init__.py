"""Types and conventions every package shares: frames, geometry, detections, grasps, the work cell.

Nothing here imports torch, pybullet, viser or any other package of this project: ``core`` sits at the
bottom of the import graph so that perception, manipulation, sim, recordings, the pipeline and the
console can all speak the same types across their borders.
"""
