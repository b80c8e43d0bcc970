"""The seeds' baselines the benchmarks measure against: the sliding-window CLIP detector, the shape-rule
heuristic grasp planner and Contact-GraspNet. Used by benchmarks and tests, never by the runtime."""
