"""Stop over ROS: how soon the arm is at rest after the console's Stop, through FollowJointTrajectory's cancel.

    python -m benchmarks.ros_stop --stops 20 --seed 1 --json benchmarks/results/ros-stop.json

``pick-console ros-sim`` runs in its own process, in step with the wall clock (as a real controller
runs); this process drives its arm with :class:`ros.arm_client.RosArm`, the console's own client. Each
stop: a joint trajectory of a few seconds (seeded direction and length, timed at the console's
default speed scale), Stop at a seeded moment while the arm moves (the stop event ``RosArm`` watches,
as the console's Stop and deadman set it), then two numbers:

- ``sim_ms``: sim time from the controller receiving the cancel to every arm joint below
  ``ros.controllers.HALTED_SPEED_RAD_S`` (the controller says it in the goal's result);
- ``wall_ms``: wall time from Stop to the first ``/joint_states`` message at rest arriving here,
  which adds the cancel's and the state's trips through DDS.

Reported: median and worst of each, the joint speed at the moment of Stop (the arm was moving), and
the machine's load.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks._report import write_report

HALTED_RE = re.compile(r"at rest (\d+) ms of sim time after the cancel")


def run(args: argparse.Namespace) -> dict[str, Any]:
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import JointState

    from core.trajectory import DEFAULT_SPEED_SCALE
    from manipulation.motion import RobotModel
    from manipulation.motion.timing import time_path
    from ros.arm_client import RosArm
    from ros.arm_config import ArmConfig
    from ros.cell import arm_description
    from ros.controllers import HALTED_SPEED_RAD_S
    from ros.testing import RosProcess, ros_env

    ros_env()
    rng = np.random.default_rng(args.seed)
    load_before = [round(v, 2) for v in os.getloadavg()]
    work = Path(tempfile.mkdtemp(prefix="ros-stop-"))
    rows: list[dict[str, Any]] = []
    with RosProcess(["ros-sim", "--no-pick", "--seed", str(args.seed), "--objects", "1"], work / "sim.log") as sim:
        sim.wait_for("ros-sim ready", 180)
        context = Context()
        rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
        try:
            node = rclpy.create_node("stop_benchmark", context=context)
            config = ArmConfig()
            arm = RosArm(node, config, arm_description(config))
            states: list[tuple[float, float]] = []
            lock = threading.Lock()

            def on_state(msg: JointState) -> None:
                names = list(msg.name)
                if len(msg.velocity) != len(names):
                    return
                speed = max(abs(float(msg.velocity[names.index(j)])) for j in config.joints)
                with lock:
                    states.append((time.monotonic(), speed))

            node.create_subscription(JointState, config.joint_states_topic, on_state, 50)
            executor = SingleThreadedExecutor(context=context)
            executor.add_node(node)
            spinner = threading.Thread(target=lambda: _spin(executor, context), daemon=True)
            spinner.start()
            arm.wait_until_available(30.0)
            robot = RobotModel(arm.describe_arm())
            home = arm.arm_positions()
            for i in range(args.stops):
                q0 = arm.arm_positions()
                q1 = home.copy()
                q1[0] += float(rng.choice([-1.0, 1.0]) * rng.uniform(0.6, 1.0))
                q1[1] += float(rng.uniform(-0.2, 0.2))
                q1[3] += float(rng.uniform(-0.3, 0.3))
                trajectory = time_path(config.joints, np.vstack([q0, q1]), robot.max_velocity, robot.max_acceleration,
                                       speed_scale=DEFAULT_SPEED_SCALE)
                at = float(rng.uniform(0.3, 0.7)) * trajectory.duration_s
                stop = threading.Event()
                stopped_at: list[float] = []

                def press(stop: threading.Event = stop, stopped_at: list[float] = stopped_at) -> None:
                    stopped_at.append(time.monotonic())
                    stop.set()

                timer = threading.Timer(at, press)
                timer.start()
                result = arm.follow_trajectory(trajectory, stop=stop)
                timer.cancel()
                if result.status != "stopped" or not stopped_at:
                    rows.append({"stop": i, "status": result.status, "reason": result.reason})
                    continue
                t_stop = stopped_at[0]
                deadline = time.monotonic() + 2.0
                rest = None
                while rest is None and time.monotonic() < deadline:
                    with lock:
                        later = [(t, v) for t, v in states if t > t_stop]
                    rest = next((t for t, v in later if v < HALTED_SPEED_RAD_S), None)
                    time.sleep(0.01)
                with lock:
                    before = [v for t, v in states if t <= t_stop]
                match = HALTED_RE.search(result.reason)
                rows.append({
                    "stop": i, "status": result.status, "stop_after_s": round(at, 3),
                    "speed_at_stop_rad_s": round(before[-1], 3) if before else None,
                    "sim_ms": float(match.group(1)) if match else None,
                    "wall_ms": round((rest - t_stop) * 1000.0, 1) if rest is not None else None,
                })
                print(f"[ros_stop] {i + 1}/{args.stops}: {rows[-1]}", file=sys.stderr, flush=True)
                here = arm.arm_positions()
                if float(np.max(np.abs(here - home))) > 1e-3:
                    back = time_path(config.joints, np.vstack([here, home]), robot.max_velocity,
                                     robot.max_acceleration, speed_scale=DEFAULT_SPEED_SCALE)
                    arm.follow_trajectory(back)
        finally:
            context.try_shutdown()
    sim_ms = [r["sim_ms"] for r in rows if r.get("sim_ms") is not None]
    wall_ms = [r["wall_ms"] for r in rows if r.get("wall_ms") is not None]
    return {
        "stops": args.stops,
        "measured": len(sim_ms),
        "sim_ms_median": float(np.median(sim_ms)) if sim_ms else None,
        "sim_ms_worst": float(np.max(sim_ms)) if sim_ms else None,
        "wall_ms_median": float(np.median(wall_ms)) if wall_ms else None,
        "wall_ms_worst": float(np.max(wall_ms)) if wall_ms else None,
        "speed_at_stop_rad_s_median": float(np.median([r["speed_at_stop_rad_s"] for r in rows
                                                       if r.get("speed_at_stop_rad_s") is not None] or [np.nan])),
        "halted_below_rad_s": HALTED_SPEED_RAD_S,
        "rows": rows,
        "load_average_before": load_before,
        "load_average_after": [round(v, 2) for v in os.getloadavg()],
        "cpu_count": os.cpu_count(),
    }


def _spin(executor: Any, context: Any) -> None:
    from rclpy.executors import ExternalShutdownException

    try:
        while context.ok():
            executor.spin_once(timeout_sec=0.05)
    except ExternalShutdownException:
        pass


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.ros_stop", description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--stops", type=int, default=20)
    parser.add_argument("--seed", type=int, default=1, help="the scene and the stops' directions and moments")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    from ros import require_ros

    require_ros()
    started = time.perf_counter()
    payload = run(args)
    payload = {"command": "python -m benchmarks.ros_stop " + " ".join(argv if argv is not None else sys.argv[1:]),
               "wall_seconds": round(time.perf_counter() - started, 1)} | payload
    write_report({k: v for k, v in payload.items() if k != "rows"}, None)
    write_report(payload, args.json, echo=False)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
