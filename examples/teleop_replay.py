"""Replay the shipped synthetic operator sequence through the teleoperation controller.

    python examples/teleop_replay.py                       # XHand, headless summary
    python examples/teleop_replay.py --hand allegro --show # animate in meshcat (prints the URL)
    python examples/teleop_replay.py --pinch-result result.json   # pinch from 'p2popt solve precise'

The sequence (reach, pinch, release, power close) is ``data/teleop_synthetic.npz``; its format is in
``data/README.md``. Regenerate it with ``p2popt teleop synth examples/data/teleop_synthetic.npz``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from p2popt.control.replay import replay_file
from p2popt.errors import P2POptError

DATA = Path(__file__).resolve().parent / "data" / "teleop_synthetic.npz"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("file", nargs="?", default=str(DATA), help="keypoint sequence (.npz)")
    parser.add_argument("--hand", default="xhand", help="xhand, inspire, allegro or a URDF path")
    parser.add_argument("--hand-config", default=None, help="YAML hand configuration (with a URDF path)")
    parser.add_argument("--pinch-result", default=None, help="'solve precise' result JSON for the pinch")
    parser.add_argument("--measurement", choices=["keypoints", "distance"], default="keypoints")
    parser.add_argument("--out", default=None, help="write the commands (.npz)")
    parser.add_argument("--show", action="store_true", help="animate in meshcat")
    args = parser.parse_args(argv)
    try:
        replay_file(
            args.file, args.hand, args.hand_config, args.pinch_result,
            show=args.show, out=args.out, measurement=args.measurement,
        )
    except P2POptError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
