"""`pick-console`: start the operator console, replay or recover a recording.

    pick-console [--host H] [--port P] [--token T | --no-token] [--seed N] ...   start the console
    pick-console replay FILE.rrd [--summary [--verbose]] [--web [--bind ADDR]]   open / summarise a recording
    pick-console recover FILE.rrd [-o OUT] [--force]                            a complete copy of a cut-short file
    pick-console calibrate --sim | --arm ros --camera ros [--setup ...] ...     measure the camera's pose (calibration.cli)
    pick-console calibrate --intrinsics IMAGE... [--camera-info-out F]        calibrate its lens from photos
    pick-console ros-sim | ros-detect | ros-pick | export ...                   the ROS 2 bridge (ros.cli)

Every flag is checked before anything slow starts; a bad one is a one-line message and exit status
2, never a traceback. Subcommands are dispatched through :data:`SUBCOMMANDS` (name -> main(argv)).
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from access import (
    TOKEN_ENV,
    bind_problem,
    exposure,
    host_addresses,
    new_token,
    port_problem,
    tls_context,
    tls_problem,
    token_problem,
)
from core.trajectory import DEFAULT_SPEED_SCALE, HARDWARE_SPEED_SCALE
from ros.cli import SUBCOMMANDS as ROS_SUBCOMMANDS
from ros.cli import add_camera_option, arm_problem, camera_cell_factory

from .guards import MAX_SEED, number_problem, text_problem

if TYPE_CHECKING:
    from console.session import SessionConfig

DEFAULT_PORT = 8080
MAX_OBJECTS = 10
MAX_MODEL_CHARS = 500


def _fail(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


def _parse(parser: argparse.ArgumentParser, argv: list[str]) -> argparse.Namespace | int:
    """Parsed arguments, or the exit status argparse chose (2 after its message, 0 for --help)."""
    try:
        return parser.parse_args(argv)
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)


# ---------------------------------------------------------------------------------------------- serve
def build_serve_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pick-console",
        description=(
            "Open-vocabulary pick console. Starts a simulated work cell (pybullet Franka Panda, table, "
            "tray, seeded objects) and a browser console: type what to pick, press Detect, choose a "
            "grasp, press Execute. Every step is recorded to a Rerun .rrd file. The console prints a URL "
            "with its session token; a browser without the token gets only a sign-in page. One browser "
            "holds control (the operator), every other one observes and can ask for control; Stop works "
            "for everyone, and the arm stops when the operator's browser goes away."
        ),
        epilog=(
            "Replay a recording: pick-console replay FILE.rrd [--summary]. "
            "Measure the camera's pose: pick-console calibrate --sim --camera-pose-out FILE, then --camera-pose FILE. "
            "Recover one cut short by a crash: pick-console recover FILE.rrd. "
            "ROS 2 (the ros extra): pick-console ros-sim | ros-detect | ros-pick QUERY | export FILE.rrd --bag OUT "
            "(each with --help)."
        ),
    )
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to listen on (default 127.0.0.1: this machine only; 0.0.0.0: every network, needs a token)")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"port to serve on, 0-65535 (default {DEFAULT_PORT}; 0 picks a free one)")
    parser.add_argument(
        "--token",
        default=None,
        help=(
            f"session token a browser must present (default: ${TOKEN_ENV} if set, else a random one, printed "
            "in the URL); at least 16 URL-safe characters"
        ),
    )
    parser.add_argument("--no-token", action="store_true",
                        help="serve without a token (only allowed on a loopback address such as 127.0.0.1)")
    parser.add_argument(
        "--certfile", type=Path, default=None, metavar="FILE",
        help=(
            "serve HTTPS (and WSS) with this PEM certificate (chain), as Jupyter does; needs --keyfile. The "
            "printed URL is then https://..., and the sign-in cookie is marked Secure. Without it the console "
            "speaks plain HTTP: on a network you do not trust, use these flags, a TLS reverse proxy or an SSH tunnel"
        ),
    )
    parser.add_argument("--keyfile", type=Path, default=None, metavar="FILE",
                        help="the unencrypted PEM private key of --certfile (needs --certfile)")
    parser.add_argument("--seed", type=int, default=0, help=f"scene seed, 0-{MAX_SEED}: same seed, same scene (default 0)")
    parser.add_argument("--objects", type=int, default=6, help=f"number of objects on the table (1-{MAX_OBJECTS}, default 6)")
    parser.add_argument(
        "--model",
        default=None,
        help=(
            "vision-language backend (default 'embedded': the small model trained on the sim's "
            "renders, shipped, offline); 'embedded:PATH' for other trained weights; 'attributes' "
            "(measured colour/size/shape words matched with MiniLM); a transformers CLIP checkpoint id "
            "or local directory (e.g. openai/clip-vit-base-patch32 where the hub is reachable); "
            "'owl:ID_OR_DIR' for OWLv2; or 'random:vit-b32' (random weights, timing only)"
        ),
    )
    parser.add_argument("--threshold", type=float, default=None, help="detection score threshold in [0, 1] (default: the backend's)")
    parser.add_argument("--no-white-balance", action="store_true",
                        help="do not correct the camera's exposure and colour cast from the table (use it when your "
                             "table's colour is not the sim's: docs/models.md)")
    parser.add_argument("--speed-scale", type=float, default=None, metavar="S",
                        help="the arm's motion speed as a share of its joint velocity limits (and, squared, its "
                             f"acceleration limits), in (0, 1] (default {DEFAULT_SPEED_SCALE}; "
                             f"{HARDWARE_SPEED_SCALE} with --arm ros)")
    parser.add_argument("--record", type=Path, default=None, help="recording file (default runs/session-<time>.rrd)")
    parser.add_argument("--no-record", action="store_true", help="do not write a recording")
    parser.add_argument("--graspable-only", action="store_true", help="only place objects the gripper can hold")
    parser.add_argument("--max-viewers", type=int, default=32, help="browser tabs connected at once, 1-256 (default 32)")
    parser.add_argument("--quiet", action="store_true", help="less viser logging")
    add_camera_option(parser)
    parser.add_argument("--camera-pose", type=Path, default=None, metavar="FILE",
                        help="the camera's pose from a calibration (the file `pick-console calibrate --camera-pose-out` "
                             "writes); frames then carry it instead of the pose the cell reports, so perception "
                             "places points where the calibration says the camera is (default: the cell's own)")
    return parser


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def camera_pose_problem(path: Path | None) -> str | None:
    """Why ``--camera-pose`` cannot be used (None when it can, or is not given)."""
    if path is None:
        return None
    from core.camera_pose import CameraPoseError, load_camera_pose

    try:
        load_camera_pose(path).cam_to_world  # noqa: B018 (a wrist camera's file has none: refuse it now)
    except CameraPoseError as exc:
        return f"--camera-pose: {exc}"
    return None


def serve_problem(args: argparse.Namespace, environ: dict[str, str] | os._Environ[str]) -> tuple[str | None, str | None]:
    """(problem, token): the first flag that is not acceptable, else the token to serve with."""
    if not 0 <= args.port <= 65535:
        return f"--port must be between 0 and 65535, got {args.port}", None
    if not 1 <= args.objects <= MAX_OBJECTS:
        return f"--objects must be between 1 and {MAX_OBJECTS}, got {args.objects}", None
    if args.threshold is not None and number_problem(args.threshold, "--threshold", 0.0, 1.0) is not None:
        return f"--threshold must be in [0, 1], got {args.threshold}", None
    if args.seed < 0:
        return f"--seed must be non-negative, got {args.seed}", None
    if args.speed_scale is None:
        args.speed_scale = HARDWARE_SPEED_SCALE if getattr(args, "arm", "sim") == "ros" else DEFAULT_SPEED_SCALE
    if not (math.isfinite(args.speed_scale) and 0.0 < args.speed_scale <= 1.0):
        return f"--speed-scale must be in (0, 1], got {args.speed_scale}", None
    if (problem := arm_problem(args)) is not None:
        return problem, None
    if (problem := camera_pose_problem(args.camera_pose)) is not None:
        return problem, None
    if args.seed > MAX_SEED:
        return f"--seed must be at most {MAX_SEED}, got {args.seed}", None
    if not 1 <= args.max_viewers <= 256:
        return f"--max-viewers must be between 1 and 256, got {args.max_viewers}", None
    if args.model is not None and (
        not args.model or len(args.model) > MAX_MODEL_CHARS or text_problem(args.model, "--model") is not None
    ):
        return f"--model must be a backend name or path of at most {MAX_MODEL_CHARS} plain characters", None
    if args.record is not None and args.no_record:
        return "--record and --no-record contradict each other: pass one", None
    token: str | None
    if args.no_token:
        if args.token is not None:
            return "--token and --no-token contradict each other: pass one", None
        token = None
    elif args.token is not None:
        given: str = args.token
        token = given
        problem = token_problem(given, "--token")
        if problem is not None:
            return problem, None
    elif TOKEN_ENV in environ:
        from_env = environ[TOKEN_ENV]
        token = from_env
        problem = token_problem(from_env, f"${TOKEN_ENV}")
        if problem is not None:
            return problem, None
    else:
        token = new_token()
    if host_addresses(args.host) is None:
        return f"--host {args.host!r} is not an IP address or a name this machine can resolve", None
    problem = bind_problem(args.host, token)
    if problem is not None:
        return problem, None
    problem = tls_problem(args.certfile, args.keyfile)
    if problem is not None:
        return problem, None
    return None, token


def session_config(args: argparse.Namespace, record_path: Path | None) -> SessionConfig:
    """The session a checked ``pick-console`` command line asks for."""
    from console.session import SessionConfig

    return SessionConfig(
        seed=args.seed,
        num_objects=args.objects,
        model=args.model,
        threshold=args.threshold,
        white_balance=not args.no_white_balance,
        speed_scale=args.speed_scale,
        record_path=record_path,
        record=not args.no_record,
        graspable_only=args.graspable_only,
    )


def _serve(argv: list[str]) -> int:
    args = _parse(build_serve_parser(), argv)
    if isinstance(args, int):
        return args
    problem, token = serve_problem(args, os.environ)
    if problem is not None:
        return _fail(problem)
    problem = port_problem(args.host, args.port)
    if problem is not None:
        return _fail(f"{problem} (another console running? pick another --port, or 0 for a free one)")
    ssl_context = None
    if args.certfile is not None:
        try:
            ssl_context = tls_context(args.certfile, args.keyfile)
        except (OSError, ValueError) as exc:  # ssl.SSLError, EncryptedKeyError: the files changed since the check
            return _fail(f"cannot serve HTTPS with --certfile {args.certfile}: {exc}")
    record_path = None
    if not args.no_record:
        from recordings.recovery import check_record_path, default_record_path

        record_path = args.record or default_record_path()
        problem = check_record_path(record_path)
        if problem is not None:
            return _fail(f"cannot record to {record_path}: {problem} (choose another --record path, or --no-record)")

    from ._memory import limit_malloc_arenas

    limit_malloc_arenas()
    # Imported here so that --help answers instantly, without loading torch and pybullet.
    from access import GateInstallError, ProxyError
    from console.serve import start_console
    from console.session import Session
    from perception import ModelLoadError

    config = session_config(args, record_path)
    model = f"model '{args.model}'" if args.model else "the default model"
    if getattr(args, "arm", "sim") == "ros":
        print(f"Connecting to the cell on ROS 2 (its camera, layout and arm's controllers) and loading {model}...",
              flush=True)
    else:
        print(f"Building the work cell (seed {args.seed}, {args.objects} objects) and loading {model}...", flush=True)
    camera_pose = None
    if args.camera_pose is not None:
        from core.camera_pose import load_camera_pose

        camera_pose = load_camera_pose(args.camera_pose)
        print(f"Camera pose from {args.camera_pose}: {camera_pose.summary()}", flush=True)
    try:
        session = Session(config, cell_factory=camera_cell_factory(args), camera_pose=camera_pose)
    except ModelLoadError as exc:
        return _fail(str(exc))
    except (OSError, RuntimeError, ValueError) as exc:  # the recording, no ROS camera stream, a cell without a pose, ...
        return _fail(f"could not start the session: {exc}")
    try:
        console = start_console(
            session, host=args.host, port=args.port, token=token, verbose=not args.quiet, max_connections=args.max_viewers,
            ssl_context=ssl_context,
        )
    except (ProxyError, GateInstallError, ValueError) as exc:
        session.close()
        return _fail(str(exc))
    except BaseException:
        session.close()
        raise
    # SIGTERM (a service manager's stop, `kill`) shuts down like Ctrl+C. Everything after the server
    # exists is inside the try: a signal that lands while the ready lines print must still stop the
    # server and the sim thread (else the process hangs).
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        print(f"Console ready: {console.url}  (Ctrl+C to quit)", flush=True)
        print(f"  Open to {exposure(args.host)} ({args.host}:{console.port}).", flush=True)
        if ssl_context is not None:
            print(f"  HTTPS with the certificate in {args.certfile}.", flush=True)
        if token is None:
            print("  No token: any program on this machine can drive the arm.", flush=True)
        else:
            print("  A browser needs the token in the URL above (or pastes it on the sign-in page).", flush=True)
        if session.recorder is not None:
            print(f"Recording to {session.recorder.path}", flush=True)
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        print("Shutting down.", flush=True)
    finally:
        console.close()
        session.close()
    return 0


# ---------------------------------------------------------------------------------------------- replay
def build_replay_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pick-console replay",
        description=(
            "Open a recorded session in the Rerun viewer, or print its episodes. A recording cut short "
            "(the console was killed) is read up to its last whole message; the viewer gets a recovered "
            "copy (FILE.recovered.rrd)."
        ),
    )
    parser.add_argument("file", type=Path, help="a .rrd file written by pick-console")
    parser.add_argument("--summary", action="store_true", help="print the episodes (query, grasp, outcome) instead of opening a viewer")
    parser.add_argument("--verbose", action="store_true", help="with --summary: also list the entity paths, every query and every operator event")
    parser.add_argument("--web", action="store_true", help="serve the web viewer locally even when a display is available")
    parser.add_argument("--bind", default="127.0.0.1",
                        help="with the web viewer: address it listens on (default 127.0.0.1: this machine only; 0.0.0.0 opens it to every network)")
    parser.add_argument("--web-port", type=int, default=9090, help="with the web viewer: its HTTP port, 0-65535 (default 9090)")
    return parser


def _replay(argv: list[str]) -> int:
    args = _parse(build_replay_parser(), argv)
    if isinstance(args, int):
        return args
    from recordings import RecordingError, read_recording, summarize_recording
    from recordings.recovery import RecoveryError, recover_recording, recovered_path_for

    if not 0 <= args.web_port <= 65535:
        return _fail(f"--web-port must be between 0 and 65535, got {args.web_port}")
    if host_addresses(args.bind) is None:
        return _fail(f"--bind {args.bind!r} is not an IP address or a name this machine can resolve")
    try:
        recording = read_recording(args.file, allow_incomplete=True)
    except RecordingError as exc:
        return _fail(str(exc))
    if args.summary:
        if not recording.complete:
            print(
                f"NOTE: {args.file} is incomplete: the console did not close it (killed, or still running). "
                "Showing everything up to its last whole message.",
                flush=True,
            )
        print(summarize_recording(recording, verbose=args.verbose))
        return 0
    source = args.file
    if not recording.complete:
        target = recovered_path_for(args.file)
        fresh = target.exists() and target.stat().st_mtime >= args.file.stat().st_mtime
        if not fresh:
            try:
                report = recover_recording(args.file, target, overwrite=True)
            except RecoveryError as exc:
                return _fail(str(exc))
            print(report.describe(), flush=True)
        print(f"{args.file} is incomplete: opening the recovered copy {target}.", flush=True)
        source = target
    from recordings import rerun_cli_path

    try:
        rerun = rerun_cli_path()
    except RecordingError:
        return _fail("the 'rerun' viewer is not installed (it comes with rerun-sdk)")
    command = [str(rerun), str(source)]
    if args.web or not os.environ.get("DISPLAY"):
        command += ["--serve-web", "--bind", args.bind, "--web-viewer-port", str(args.web_port)]
        print(f"Serving the Rerun web viewer on {args.bind} ({exposure(args.bind)}); the URL follows.", flush=True)
    try:
        return subprocess.call(command)
    except KeyboardInterrupt:
        return 0


# ---------------------------------------------------------------------------------------------- recover
def build_recover_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pick-console recover",
        description=(
            "Write a complete copy of a recording that was cut short (the console was killed or crashed): "
            "everything up to the last whole message, as a file `rerun rrd verify` accepts. The original "
            "is never changed."
        ),
    )
    parser.add_argument("file", type=Path, help="the cut-short .rrd file")
    parser.add_argument("-o", "--output", type=Path, default=None, help="where to write (default FILE.recovered.rrd)")
    parser.add_argument("--force", action="store_true", help="replace the output if it exists")
    return parser


def _recover(argv: list[str]) -> int:
    args = _parse(build_recover_parser(), argv)
    if isinstance(args, int):
        return args
    from recordings import RecordingError, read_episodes, read_recording
    from recordings.recovery import RecoveryError, recover_recording

    try:
        report = recover_recording(args.file, args.output, overwrite=args.force)
        episodes = read_episodes(read_recording(report.output, allow_incomplete=not report.recovered))
    except (RecoveryError, RecordingError) as exc:
        return _fail(str(exc))
    print(report.describe())
    print(f"{len(episodes)} episode(s) in {report.output}.")
    return 0


def _calibrate(argv: list[str]) -> int:
    from calibration.cli import main as calibrate_main

    return calibrate_main(argv, prog="pick-console calibrate")


SUBCOMMANDS: dict[str, Callable[[list[str]], int]] = {
    "replay": _replay,
    "recover": _recover,
    "calibrate": _calibrate,
    **ROS_SUBCOMMANDS,  # ros-sim, ros-detect, ros-pick, export (each says what to install without the ros extra)
}
"""``pick-console NAME ...`` runs ``SUBCOMMANDS[NAME](rest of argv)``; anything else starts the console."""


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in SUBCOMMANDS:
        return SUBCOMMANDS[argv[0]](argv[1:])
    return _serve(argv)


if __name__ == "__main__":
    raise SystemExit(main())
