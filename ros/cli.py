"""The ROS 2 subcommands of ``pick-console`` and the ``--camera ros`` hook (the ``ros`` extra).

    pick-console ros-sim [--seed N] [--objects K] [--rate HZ] [--no-pick] ...   sim camera + controllers + /pick action
    pick-console ros-detect [--query Q] [--model NAME] ...                       the detection node
    pick-console ros-pick QUERY [--cancel-after-phase PHASE] ...                 send one Pick goal, print the result
    pick-console export FILE.rrd --bag OUT                                       a recording as a ROS 2 bag (MCAP)
    pick-console ros-pick QUERY --arm ros [--arm-config F] ...                  the pipeline here, driving the arm's controllers
    pick-console --camera ros [--arm ros] ...                                    the console on the ROS camera (and arm)

``console.cli`` takes these from here (:data:`SUBCOMMANDS`, :func:`add_camera_option`,
:func:`camera_cell_factory`); they live in ros/ because they are the bridge's own command lines, and
nothing here imports the console. Without the extra each command says what to install and exits
with 2. Importing this module loads neither rclpy nor torch (``pick-console --help`` imports it).
Runs standalone too: ``python -m ros.cli ros-sim ...``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from core.grasp import PICK_PHASES

if TYPE_CHECKING:
    from core.cell import WorkCell

COMMANDS = ("ros-sim", "ros-detect", "ros-pick", "ros-camera-pose", "export")


def _parse(parser: argparse.ArgumentParser, argv: list[str]) -> argparse.Namespace | int:
    """Parsed arguments, or the exit status argparse chose (2 after its message, 0 for --help)."""
    try:
        return parser.parse_args(argv)
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)


def _positive(value: str) -> float:
    number = float(value)
    if not number > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {value}")
    return number


def _unit(value: str) -> float:
    number = float(value)
    if not 0.0 <= number <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {value}")
    return number


def _model_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", default=None,
                        help="vision-language backend, as for the console (default: the detector's default, the shipped embedded model)")
    parser.add_argument("--threshold", type=_unit, default=None, help="detection score threshold in [0, 1] (default: the backend's)")
    parser.add_argument("--no-white-balance", action="store_true",
                        help="do not correct the camera's exposure and colour cast from the table (docs/models.md)")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")


def build_sim_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pick-console ros-sim",
        description=(
            "Publish a seeded sim work cell on ROS 2: rgb8 image, 32FC1 depth, camera info, camera pose and "
            "/tf_static, /joint_states, /cell/fixtures; serve the arm's controllers as ros2_control does "
            "(FollowJointTrajectory on /panda_arm_controller/follow_joint_trajectory, GripperCommand on "
            "/panda_hand_controller/gripper_cmd: what `pick-console --camera ros --arm ros` drives); and serve "
            "the /pick action (pick_console_interfaces/action/Pick) on the same sim, so picks move what the camera sees."
        ),
    )
    parser.add_argument("--seed", type=int, default=0, help="scene seed (default 0)")
    parser.add_argument("--objects", type=int, default=6,
                        help="objects on the table (0-10, default 6; 0: a bare table, to calibrate on)")
    parser.add_argument("--graspable-only", action="store_true", help="only objects the gripper can hold")
    parser.add_argument("--entries", default=None, metavar="NAMES",
                        help="comma-separated catalog names to place, in order, instead of a drawn set (overrides --objects)")
    parser.add_argument("--rate", type=_positive, default=15.0, help="camera frames per second (default 15)")
    parser.add_argument("--joint-rate", type=_positive, default=50.0, help="joint states per second at rest (default 50)")
    parser.add_argument("--always-render", action="store_true", help="render every frame (default: only when the sim moved)")
    parser.add_argument("--no-pick", action="store_true", help="do not serve the pick action (no model is loaded)")
    parser.add_argument("--no-controllers", action="store_true",
                        help="do not serve the arm's FollowJointTrajectory and GripperCommand actions")
    parser.add_argument("--arm-config", type=Path, default=None,
                        help="YAML naming the controllers and joints (default: MoveIt's Panda names, see docs/ros.md)")
    parser.add_argument("--no-realtime", action="store_true",
                        help="run the arm's goals as fast as the sim computes (default: in step with the wall clock)")
    parser.add_argument("--tiny-renderer", action="store_true", help="render on the CPU tiny renderer instead of EGL")
    parser.add_argument("--camera-pose", type=Path, default=None, metavar="FILE",
                        help="publish this calibration's camera pose (a `pick-console calibrate --camera-pose-out` file) "
                             "on /tf_static and camera/pose, as a real cell publishes its calibration, while the sim "
                             "renders from its own camera (default: the sim's true pose); with --wrist-camera, an "
                             "eye-in-hand file: the mount the frames' poses are built from")
    parser.add_argument("--calibration-board", action="store_true",
                        help="a ChArUco board (the one `pick-console calibrate` looks for), to calibrate the camera "
                             "over ROS (`pick-console calibrate --arm ros`): fixed to the hand, or with "
                             "--wrist-camera lying on the table in the wrist camera's view")
    parser.add_argument("--wrist-camera", action="store_true",
                        help="stream a camera on the hand (its mount moved by the seed, as `calibrate --sim --setup "
                             "eye-in-hand` has it) instead of the fixed one, for calibrating (with --no-pick); its pose "
                             "travels in camera/pose only, built from the mount as designed (or --camera-pose's)")
    parser.add_argument("--duration", type=_positive, default=None, help="stop after this many seconds (default: Ctrl+C)")
    _model_options(parser)
    return parser


def build_detect_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pick-console ros-detect",
        description=(
            "The open-vocabulary detector as a ROS 2 node: subscribes to camera/color/image_raw, "
            "camera/aligned_depth_to_color/image_raw, camera/color/camera_info and camera/pose (or /tf_static); "
            "takes the query from the 'query' parameter or the detect/query topic; publishes detect/detections "
            "(vision_msgs/Detection2DArray), detect/detections_3d, detect/objects (PointCloud2), detect/markers "
            "and detect/stats. The newest frame wins; dropped frames are counted."
        ),
    )
    parser.add_argument("--query", default="", help="initial query, e.g. 'the red cube' (or set it later on detect/query)")
    parser.add_argument("--stats-period", type=_positive, default=1.0, help="seconds between stats (default 1)")
    parser.add_argument("--slop", type=float, default=0.0, help="max colour/depth stamp difference in seconds (default 0: exact)")
    parser.add_argument("--duration", type=_positive, default=None, help="stop after this many seconds (default: Ctrl+C)")
    parser.add_argument("--best-effort", action="store_true", help="subscribe best effort (for cameras that publish so; default reliable)")
    parser.add_argument("--stats-json", type=Path, default=None, help="write the totals here as JSON on exit")
    parser.add_argument("--executor", choices=("events", "single"), default="events",
                        help="rclpy executor: events (C++ dispatch, default) or single (SingleThreadedExecutor)")
    _model_options(parser)
    return parser


def _pose7(values: Sequence[str]) -> tuple[float, ...]:
    return tuple(float(v) for v in values)


def build_pick_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pick-console ros-pick",
        description=(
            "Send one goal to the /pick action (served by `pick-console ros-sim`), print each phase as it starts "
            "and the outcome from physics as JSON. Exit 0 on success, 1 on a failed or canceled pick, 2 when no "
            "server answered."
        ),
    )
    parser.add_argument("query", help="what to pick, e.g. 'the red cube'")
    parser.add_argument("--timeout", type=_positive, default=180.0, help="seconds to wait for the result (default 180)")
    parser.add_argument("--server-timeout", type=_positive, default=30.0, help="seconds to wait for the server (default 30)")
    parser.add_argument("--cancel-after-phase", choices=PICK_PHASES, default=None, help="cancel once this phase starts (a Stop test)")
    parser.add_argument(
        "--grasp-pose", nargs=7, metavar=("X", "Y", "Z", "QX", "QY", "QZ", "QW"), default=None,
        help="grasp override: gripper pose in the world frame (checked and scored like any candidate)",
    )
    parser.add_argument(
        "--arm", choices=("action", "ros"), default="action",
        help="'action': send the goal to ros-sim's /pick action (default); 'ros': run the pipeline here, on the "
             "camera topics, and drive the arm's controllers (FollowJointTrajectory, GripperCommand) itself; the "
             "outcome then comes from the sensors",
    )
    parser.add_argument("--arm-config", type=Path, default=None, metavar="FILE",
                        help="with --arm ros: YAML naming the controllers, joints and frames (default: MoveIt's Panda)")
    parser.add_argument("--speed-scale", type=float, default=None, metavar="S",
                        help="with --arm ros: the share of the joint limits the motion is timed for, in (0, 1] "
                             "(default 0.25)")
    _model_options(parser)
    return parser


def build_export_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pick-console export",
        description=(
            "Write a session recording as a ROS 2 bag in MCAP storage with standard types: camera images, "
            "camera info, /tf, the scene and object clouds, detections (vision_msgs), joint states, session events."
        ),
    )
    parser.add_argument("file", type=Path, help="a .rrd file written by pick-console")
    parser.add_argument("--bag", type=Path, required=True, help="the bag directory to create (holds metadata.yaml and the .mcap)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing bag directory")
    return parser


def _missing(interfaces: bool = True) -> int | None:
    from ros import missing_ros

    message = missing_ros(interfaces=interfaces)
    if message is None:
        return None
    print(f"error: {message}", file=sys.stderr)
    return 2


def _ros_sim(argv: list[str]) -> int:
    args = _parse(build_sim_parser(), argv)
    if isinstance(args, int):
        return args
    if not 0 <= args.objects <= 10:
        print(f"error: --objects must be between 0 and 10, got {args.objects}", file=sys.stderr)
        return 2
    entries = tuple(n.strip() for n in args.entries.split(",") if n.strip()) if args.entries else None
    if entries is not None:
        from sim import CATALOG

        known = {e.name for e in CATALOG}
        unknown = [n for n in entries if n not in known]
        if unknown or not 1 <= len(entries) <= 10:
            print(f"error: --entries must name 1-10 catalog objects; unknown: {unknown}", file=sys.stderr)
            return 2
    if args.wrist_camera and not args.no_pick:
        print("error: --wrist-camera needs --no-pick: the pick action perceives through a fixed camera, and this "
              "one rides on the hand", file=sys.stderr)
        return 2
    if args.camera_pose is not None:
        from core.camera_pose import CameraPoseError, load_camera_pose

        try:
            pose = load_camera_pose(args.camera_pose)
            if not args.wrist_camera:
                pose.cam_to_world  # noqa: B018 (refuse a wrist camera's file now)
            elif pose.setup != "eye_in_hand":
                raise CameraPoseError(f"{args.camera_pose}: --wrist-camera needs an eye_in_hand file (the camera "
                                      f"in the gripper frame), this one is {pose.setup}")
        except CameraPoseError as exc:
            print(f"error: --camera-pose: {exc}", file=sys.stderr)
            return 2
    if (code := _missing()) is not None:
        return code
    from ros.launch import SimOptions, print_ready, run_sim

    options = SimOptions(
        seed=args.seed, objects=args.objects, graspable_only=args.graspable_only, entries=entries, rate_hz=args.rate,
        joint_rate_hz=args.joint_rate, always_render=args.always_render, pick=not args.no_pick, model=args.model,
        threshold=args.threshold, white_balance=not args.no_white_balance, threads=args.threads, duration_s=args.duration,
        use_egl=False if args.tiny_renderer else None, controllers=not args.no_controllers,
        arm_config=str(args.arm_config) if args.arm_config else None, realtime=not args.no_realtime,
        camera_pose=str(args.camera_pose) if args.camera_pose else None, calibration_board=args.calibration_board,
        wrist_camera=args.wrist_camera,
    )
    if options.arm_config is not None:
        from ros.arm_config import ArmConfigError, load_arm_config

        try:
            load_arm_config(options.arm_config)
        except ArmConfigError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    return run_sim(options, ready=print_ready)


def _ros_detect(argv: list[str]) -> int:
    args = _parse(build_detect_parser(), argv)
    if isinstance(args, int):
        return args
    if (code := _missing()) is not None:
        return code
    from ros.launch import DetectOptions, print_ready, run_detect

    options = DetectOptions(
        query=args.query, model=args.model, threshold=args.threshold, white_balance=not args.no_white_balance, threads=args.threads,
        stats_period_s=args.stats_period, slop_s=args.slop, duration_s=args.duration,
        stats_json=str(args.stats_json) if args.stats_json else None, best_effort=args.best_effort,
        executor=args.executor,
    )
    return run_detect(options, ready=print_ready)


def _ros_pick(argv: list[str]) -> int:
    args = _parse(build_pick_parser(), argv)
    if isinstance(args, int):
        return args
    if (code := _missing()) is not None:
        return code
    from ros.launch import PickOptions, run_pick, run_pick_here

    options = PickOptions(
        query=args.query, timeout_s=args.timeout, server_timeout_s=args.server_timeout,
        cancel_after_phase=args.cancel_after_phase, grasp_pose=_pose7(args.grasp_pose) if args.grasp_pose else None,
        arm_config=str(args.arm_config) if args.arm_config else None, speed_scale=args.speed_scale,
        model=args.model, threshold=args.threshold, white_balance=not args.no_white_balance, threads=args.threads,
    )
    if args.arm != "ros":
        return run_pick(options, out=lambda line: print(line, flush=True))
    problem = arm_problem(argparse.Namespace(arm="ros", camera="ros", arm_config=args.arm_config))
    if problem is None and args.speed_scale is not None and not 0.0 < args.speed_scale <= 1.0:
        problem = f"--speed-scale must be in (0, 1], got {args.speed_scale}"
    if problem is not None:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    return run_pick_here(options, out=lambda line: print(line, flush=True))


def _export(argv: list[str]) -> int:
    args = _parse(build_export_parser(), argv)
    if isinstance(args, int):
        return args
    from ros import RosUnavailable, require_rosbags

    try:
        require_rosbags()
    except RosUnavailable as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    from recordings import RecordingError
    from ros.bag_export import BagExportError, export_bag

    try:
        summary = export_bag(args.file, args.bag, overwrite=args.overwrite)
    except (RecordingError, BagExportError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.bag} (MCAP): " + ", ".join(f"{topic} {count}" for topic, count in sorted(summary.items())))
    return 0


def build_camera_pose_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pick-console ros-camera-pose",
        description=(
            "Publish a calibration's camera pose (the file `pick-console calibrate --camera-pose-out` writes) on "
            "/tf_static as world -> the camera's optical frame, latched, as a real cell publishes its hand-eye "
            "calibration; `pick-console --camera ros` and ros-detect read the camera's pose from there. Runs until "
            "Ctrl+C or SIGTERM."
        ),
    )
    parser.add_argument("file", type=Path, help="the camera-pose file (an eye-to-hand calibration)")
    parser.add_argument("--world-frame", default="world", help="the parent frame (default: world)")
    parser.add_argument("--camera-frame", default=None,
                        help="the child frame: the camera driver's optical frame, the frame_id of its images "
                             "(default: the file's camera_frame, camera_color_optical_frame)")
    parser.add_argument("--duration", type=_positive, default=None, help="stop after this many seconds (default: Ctrl+C)")
    return parser


def _ros_camera_pose(argv: list[str]) -> int:
    args = _parse(build_camera_pose_parser(), argv)
    if isinstance(args, int):
        return args
    from core.camera_pose import CameraPoseError, load_camera_pose

    try:
        load_camera_pose(args.file).cam_to_world  # noqa: B018 (refuse a wrist camera's file before ROS starts)
    except CameraPoseError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if (code := _missing()) is not None:
        return code
    from ros.launch import CameraPoseOptions, print_ready, run_camera_pose

    return run_camera_pose(CameraPoseOptions(str(args.file), args.world_frame, args.camera_frame, args.duration),
                           ready=print_ready)


SUBCOMMANDS: dict[str, Callable[[list[str]], int]] = {
    "ros-sim": _ros_sim,
    "ros-detect": _ros_detect,
    "ros-pick": _ros_pick,
    "ros-camera-pose": _ros_camera_pose,
    "export": _export,
}
"""``pick-console NAME ARGS``: ``SUBCOMMANDS[NAME](ARGS)`` (merged into console.cli's table)."""


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``argv`` = [command, args...] with command one of :data:`COMMANDS`."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in SUBCOMMANDS:
        print(f"usage: pick-console {{{','.join(COMMANDS)}}} ... (see pick-console COMMAND --help)", file=sys.stderr)
        return 2
    return SUBCOMMANDS[argv[0]](argv[1:])


# ---------------------------------------------------------------------------------------------- --camera ros
def add_camera_option(parser: argparse.ArgumentParser) -> None:
    """``--camera {sim,ros}`` on the console's parser."""
    parser.add_argument(
        "--camera",
        choices=("sim", "ros"),
        default="sim",
        help=(
            "where camera frames come from: 'sim' renders them (default); 'ros' takes the latest synchronised "
            "frame from the ROS 2 camera topics (e.g. `pick-console ros-sim --seed N` with the same --seed and "
            "--objects); the arm stays the console's own sim unless --arm ros (needs the ros extra)"
        ),
    )
    parser.add_argument(
        "--arm",
        choices=("sim", "ros"),
        default="sim",
        help=(
            "what moves: 'sim' the console's own sim arm (default); 'ros' an arm's ROS 2 controllers "
            "(FollowJointTrajectory, GripperCommand, /joint_states), e.g. `pick-console ros-sim` or a real "
            "arm's ros2_control stack; needs --camera ros; picks are judged from the sensors; "
            "--speed-scale defaults to 0.25"
        ),
    )
    parser.add_argument("--arm-config", type=Path, default=None, metavar="FILE",
                        help="with --arm ros: YAML naming the arm's controllers, joints and frames (default: MoveIt's "
                             "Panda names; see docs/ros.md)")


def arm_problem(args: argparse.Namespace) -> str | None:
    """Why ``--arm`` / ``--arm-config`` cannot be used as given (None when they can)."""
    if getattr(args, "arm", "sim") != "ros":
        return "--arm-config needs --arm ros" if getattr(args, "arm_config", None) is not None else None
    if getattr(args, "camera", "sim") != "ros":
        return "--arm ros needs --camera ros: the arm's cell is seen through its own camera, not the console's sim"
    if args.arm_config is not None:
        from ros.arm_config import ArmConfigError, load_arm_config

        try:
            load_arm_config(args.arm_config)
        except ArmConfigError as exc:
            return str(exc)
    return None


def camera_cell_factory(args: argparse.Namespace) -> Callable[[int], WorkCell] | None:
    """The Session's cell factory for ``--camera ros`` (None for ``--camera sim``: the default cell).

    Reads ``args.camera``, ``args.objects`` and ``args.graspable_only``. Raises ``ros.RosUnavailable`` (a
    RuntimeError saying what to install) when the extra is missing; the factory's first cell raises
    ``ros.camera_cell.CameraStreamError`` (a RuntimeError saying what to start) when no frame arrives.
    """
    if getattr(args, "camera", "sim") != "ros":
        return None
    from ros import require_ros

    require_ros()
    from ros.camera_cell import CameraStreamError, RosCameraCell
    from ros.launch import default_discovery
    from sim import SceneSpec, SimWorld

    default_discovery()
    if getattr(args, "arm", "sim") == "ros":
        from ros.arm_config import load_arm_config
        from ros.cell import RosCell

        arm_config = load_arm_config(getattr(args, "arm_config", None))

        def ros_cell(seed: int) -> WorkCell:
            del seed  # the scene is whatever the arm's cell holds
            return RosCell(arm_config)

        return ros_cell
    first = [True]

    def factory(seed: int) -> WorkCell:
        world = SimWorld(SceneSpec(seed=seed, num_objects=args.objects, graspable_only=args.graspable_only))
        cell = RosCameraCell(world)
        if first[0]:
            first[0] = False
            try:
                cell.capture()
            except CameraStreamError:
                cell.close()
                raise
        return cell

    return factory


if __name__ == "__main__":
    raise SystemExit(main())
