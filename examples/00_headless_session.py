"""Headless session: query -> detect -> grasp -> execute, with no GUI.

The console's GUI is a thin layer over ``console.Session``; this example drives that same session from a
script, the way the tests and the soak benchmark do.

Features:

- a seeded sim work cell (``sim.SimWorld``, the ``core.cell.WorkCell`` the pick pipeline runs on),
  built here and handed to the session;
- ``Session.detect``: one camera frame, proposals, grounding with the default embedded model; the best
  detection is selected and its grasp candidates are planned, ranked, each valid or refused with a reason;
- the best valid grasp is selected and executed by the simulated Panda; the outcome comes from physics;
- an optional Rerun recording (``--record FILE.rrd``), which ``examples/01_replay.py`` reads back.

Run::

    .venv/bin/python examples/00_headless_session.py --seed 0 --query "red cube" --record runs/example.rrd

Prints the scene, the detections, the chosen grasp and a last line ``outcome: success ...`` or
``outcome: failed ...``; exits 0 when the pick succeeded.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

# The models load from local files; never reach for the hub.
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--seed", type=int, default=0, help="scene seed (default 0)")
    parser.add_argument("--objects", type=int, default=6, help="objects on the table (default 6)")
    parser.add_argument("--query", default="red cube", help="what to pick, in plain words (default 'red cube')")
    parser.add_argument("--model", default=None, help="encoder backend (default: the console's, 'embedded')")
    parser.add_argument("--record", type=Path, default=None, metavar="PATH", help="write a Rerun recording here")
    args = parser.parse_args(argv)

    # Heavy imports (torch, pybullet) after the arguments, so that --help answers at once.
    from console import Session, SessionConfig, SessionError
    from sim import SceneSpec, SimWorld

    config = SessionConfig(
        seed=args.seed, num_objects=args.objects, record_path=args.record, record=args.record is not None
    )
    if args.model is not None:
        config.model = args.model
    cell = SimWorld(SceneSpec(seed=args.seed, num_objects=args.objects))
    print(f"scene: seed {args.seed}, {len(cell.objects)} objects: " + ", ".join(o.entry.name for o in cell.objects))

    session = Session(config, cell=cell)  # the session owns the cell from here on and closes it
    try:
        try:
            result = session.detect(args.query)
        except SessionError as exc:
            print(f"outcome: not attempted (detect refused: {exc})")
            return 1
        print(f"detect {args.query!r}: {len(result.detections)} detection(s)")
        for detection in result.detections:
            print(f"  {detection.label} (proposal {detection.proposal.proposal_id})")
        valid = [i for i, grasp in enumerate(session.grasps) if grasp.valid]
        print(f"grasps: {len(session.grasps)} candidate(s), {len(valid)} valid")
        if not valid:
            print(f"outcome: not attempted ({session.status})")
            return 1

        grasp = session.select_grasp(valid[0])  # candidates are ranked: the first valid one is the best
        print(f"grasp #{valid[0]}: {grasp.approach}, score {grasp.score:.2f}, width {grasp.width * 100:.1f} cm")
        try:
            outcome = session.execute()
        except SessionError as exc:
            print(f"outcome: not attempted (execute refused: {exc})")
            return 1
        if outcome.success:
            print(f"outcome: success (lifted, carried, placed in the tray; {outcome.sim_seconds:.1f} s sim)")
        else:
            print(f"outcome: failed during {outcome.failed_phase}: {outcome.reason}")
    finally:
        session.close()  # closes the recording too: its footer is written here
    if args.record is not None:
        print(f"recording: {args.record}")
    return 0 if outcome.success else 1


if __name__ == "__main__":
    raise SystemExit(main())
