"""`surgvil-label export EPISODE_DIR... --format lerobot|gr00t --out DIR [--camera-motion split|drop|keep]`."""

from __future__ import annotations

import argparse
from pathlib import Path

from surgvil_label.export import CAMERA_MOTION, FORMATS


def add_commands(commands) -> None:
    export = commands.add_parser(
        "export", help="write labelled episodes as a LeRobot v3.0 or GR00T dataset",
        description="Writes labelled episode folders (with poses.json) as one dataset that a trainer's stock "
                    "loader reads: lerobot = LeRobot v3.0 with relative actions; gr00t = LeRobot v2.1 + "
                    "meta/modality.json with absolute poses (Isaac-GR00T, GR00T-H).")
    export.add_argument("episodes", type=Path, nargs="+", metavar="EPISODE_DIR", help="episode folders from `label`")
    export.add_argument("--format", required=True, choices=FORMATS)
    export.add_argument("--out", type=Path, required=True, help="the dataset folder to write (must be new or empty)")
    export.add_argument("--speed", type=float, default=None,
                        help="resampling speed factor (default 1.2, the paper's; 1.0 keeps the video's timing)")
    export.add_argument("--crf", type=int, default=20, help="H.264 quality, 0-51, lower is better (default 20)")
    export.add_argument("--camera-motion", default="split", choices=CAMERA_MOTION,
                        help="episodes whose endoscope moved or that hold a cut (camera_motion.json): split = "
                             "export each still stretch as its own episode, so no action spans a turn or a cut "
                             "(default); drop = leave such episodes out; keep = export them whole")
    export.add_argument("--min-frames", type=int, default=10, metavar="N",
                        help="with split: leave out still stretches shorter than N source frames (default 10)")
    export.add_argument("--overwrite", action="store_true", help="replace OUT if it holds files")
    export.set_defaults(run=_export)


def _export(args: argparse.Namespace) -> int:
    from surgvil_label.export.dataset import ExportConfig, export_dataset
    from surgvil_label.terminal import progress_bar

    speed = {} if args.speed is None else {"speed": args.speed}
    config = ExportConfig(**speed, crf=args.crf, camera_motion=args.camera_motion, min_frames=args.min_frames)
    manifest = export_dataset(args.episodes, args.out, args.format, config=config, overwrite=args.overwrite,
                              progress=progress_bar(f"export {args.format}"))
    size = sum(f["bytes"] for f in manifest["files"].values())
    print(f"{args.out}: {manifest['total_episodes']} episodes, {manifest['total_frames']} frames "
          f"({args.format}, speed x{config.speed}, camera motion: {config.camera_motion}), {size / 1e6:.1f} MB")
    return 0
