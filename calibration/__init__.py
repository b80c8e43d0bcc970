"""Hand-eye calibration: a ChArUco board (``board``), the solvers (``solve``: every OpenCV hand-eye method,
a reprojection refinement, residuals) and the sim's eye-to-hand run (``sim``, ``python -m calibration``).

Eye-to-hand first: a fixed camera, the board on the gripper; the answer is the camera's pose in the
robot's base frame. ``sim`` is imported on demand (it builds a pybullet world); ``board`` and ``solve``
need only OpenCV and numpy.
"""
