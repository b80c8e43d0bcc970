"""Hand-eye calibration: a ChArUco board (``board``), the solvers (``solve``: every OpenCV hand-eye method,
a reprojection refinement, residuals, for both setups) and the sim's runs (``sim``: eye-to-hand,
``sim_eye_in_hand``: eye-in-hand; ``python -m calibration``).

Eye-to-hand: a fixed camera, the board on the gripper; the answer is the camera's pose in the robot's
base frame. Eye-in-hand: a camera on the wrist, the board fixed on the table; the answer is the camera's
pose in the gripper frame. ``sim`` and ``sim_eye_in_hand`` are imported on demand (they build a pybullet
world); ``board`` and ``solve`` need only OpenCV and numpy.
"""
