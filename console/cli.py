"""`pick-console`: start the operator console, or replay a recording.

    pick-console [--seed N] [--objects K] [--model NAME] [--port P] ...   start the console
    pick-console replay FILE.rrd [--summary [--verbose]]                 open / summarise a recording
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

from ._defaults import DEFAULT_MODEL

DEFAULT_PORT = 8080


def build_serve_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pick-console",
        description=(
            "Open-vocabulary pick console. Starts a simulated work cell (pybullet Franka Panda, table, "
            "tray, seeded objects) and a browser console: type what to pick, press Detect, choose a "
            "grasp, press Execute. Every step is recorded to a Rerun .rrd file."
        ),
        epilog="Replay a recording with: pick-console replay FILE.rrd [--summary]",
    )
    parser.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"port to serve on (default {DEFAULT_PORT}; 0 picks a free one)")
    parser.add_argument("--seed", type=int, default=0, help="scene seed: same seed, same scene (default 0)")
    parser.add_argument("--objects", type=int, default=6, help="number of objects on the table (1-10, default 6)")
    parser.add_argument(
        "--model",
        default=DEFAULT_MODEL,
        help=(
            f"vision-language backend (default '{DEFAULT_MODEL}': the small model trained on the sim's "
            "renders, shipped, offline); 'embedded:PATH' for other trained weights; 'attributes' "
            "(measured colour/size/shape words matched with MiniLM); a transformers CLIP checkpoint id "
            "or local directory (e.g. openai/clip-vit-base-patch32 where the hub is reachable); "
            "'owl:ID_OR_DIR' for OWLv2; or 'random:vit-b32' (random weights, timing only)"
        ),
    )
    parser.add_argument("--threshold", type=float, default=None, help="detection score threshold in [0, 1] (default: the backend's)")
    parser.add_argument("--record", type=Path, default=None, help="recording file (default runs/session-<time>.rrd)")
    parser.add_argument("--no-record", action="store_true", help="do not write a recording")
    parser.add_argument("--graspable-only", action="store_true", help="only place objects the gripper can hold")
    parser.add_argument("--quiet", action="store_true", help="less viser logging")
    return parser


def build_replay_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pick-console replay",
        description="Open a recorded session in the Rerun viewer, or print its episodes.",
    )
    parser.add_argument("file", type=Path, help="a .rrd file written by pick-console")
    parser.add_argument("--summary", action="store_true", help="print the episodes (query, grasp, outcome) instead of opening a viewer")
    parser.add_argument("--verbose", action="store_true", help="with --summary: also list the entity paths, every query and every operator event")
    parser.add_argument("--web", action="store_true", help="serve the web viewer locally even when a display is available")
    return parser


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def _serve(args: argparse.Namespace) -> int:
    if not 1 <= args.objects <= 10:
        print(f"error: --objects must be between 1 and 10, got {args.objects}", file=sys.stderr)
        return 2
    if args.threshold is not None and not 0.0 <= args.threshold <= 1.0:
        print(f"error: --threshold must be in [0, 1], got {args.threshold}", file=sys.stderr)
        return 2
    from ._memory import limit_malloc_arenas

    limit_malloc_arenas()
    if args.seed < 0:
        print(f"error: --seed must be non-negative, got {args.seed}", file=sys.stderr)
        return 2
    # Imported here so that --help answers instantly, without loading torch and pybullet.
    from console.gui import serve
    from console.session import Session, SessionConfig
    from perception import ModelLoadError

    config = SessionConfig(
        seed=args.seed,
        num_objects=args.objects,
        model=args.model,
        threshold=args.threshold,
        record_path=args.record,
        record=not args.no_record,
        graspable_only=args.graspable_only,
    )
    print(f"Building the work cell (seed {args.seed}, {args.objects} objects) and loading model '{args.model}'...", flush=True)
    try:
        session = Session(config)
    except ModelLoadError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        server, gui = serve(session, host=args.host, port=args.port, verbose=not args.quiet)
    except BaseException:
        session.close()
        raise
    # SIGTERM (a service manager's stop, `kill`) shuts down like Ctrl+C. Everything after the server
    # exists is inside the try: a signal that lands while the ready lines print must still stop the
    # server and the sim thread (else the process hangs).
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        print(f"Console ready: http://{args.host}:{server.get_port()}  (Ctrl+C to quit)", flush=True)
        if session.recorder is not None:
            print(f"Recording to {session.recorder.path}", flush=True)
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        print("Shutting down.", flush=True)
    finally:
        gui.close()
        server.stop()
        session.close()
    return 0


def _replay(args: argparse.Namespace) -> int:
    from recordings import RecordingError, read_recording, summarize_recording

    try:
        recording = read_recording(args.file)
    except RecordingError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.summary:
        print(summarize_recording(recording, verbose=args.verbose))
        return 0
    rerun = shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")
    if rerun is None:
        print("error: the 'rerun' viewer is not installed (it comes with rerun-sdk)", file=sys.stderr)
        return 2
    command = [rerun, str(args.file)]
    if args.web or not os.environ.get("DISPLAY"):
        command.append("--serve-web")
        print("No display: serving the Rerun web viewer locally (the URL follows).", flush=True)
    return subprocess.call(command)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "replay":
        return _replay(build_replay_parser().parse_args(argv[1:]))
    return _serve(build_serve_parser().parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
