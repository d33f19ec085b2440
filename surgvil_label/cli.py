"""`surgvil-label ...`: the pipeline on one machine, no service needed."""

from __future__ import annotations

import argparse
import json
import sys
from importlib.metadata import entry_points
from pathlib import Path

from surgvil_label.export.commands import add_commands as add_export_commands
from surgvil_label.instruments import available_instruments
from surgvil_label.segment.commands import add_commands
from surgvil_label.terminal import check_device, progress_bar

DEMO = {"instrument": "lnd", "frames": 90, "seed": 7, "needle": True}


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except (ValueError, FileExistsError) as e:
        print(f"surgvil-label {args.command}: error: {e}", file=sys.stderr)
        return 2


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="surgvil-label", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)

    synth = commands.add_parser("synth", help="write a synthetic episode with exact ground truth")
    synth.add_argument("out_dir", type=Path)
    synth.add_argument("--instrument", default="lnd", choices=available_instruments(),
                       help="lnd (large needle driver) or mcs (monopolar curved scissors)")
    synth.add_argument("--frames", type=int, default=90)
    synth.add_argument("--seed", type=int, default=0)
    synth.add_argument("--size", type=_size, default=(960, 540), metavar="WxH")
    synth.add_argument("--fps", type=float, default=30.0)
    synth.add_argument("--needle", action="store_true", help="add a suture needle with its thread")
    synth.add_argument("--tools", type=int, default=1, choices=(1, 2, 3),
                       help="instruments in view; --instrument is the first, the others lnd or mcs at random, "
                            "crossing and occluding each other (instances/ and gt.json 'tools')")
    synth.add_argument("--camera-motion", default="none", choices=("none", "pan", "shake"),
                       help="turn the endoscope: pan sweeps or shake bursts (gt.json 'camera_motion')")
    synth.add_argument("--cut-at", type=int, default=None, metavar="F",
                       help="cut to a new shot at frame F: new background and tool placement")
    synth.add_argument("--overwrite", action="store_true", help="replace OUT_DIR if it holds files")
    synth.set_defaults(run=_synth)

    fit = commands.add_parser("fit", help="fit the instrument to every frame: poses.json")
    fit.add_argument("video", type=Path)
    fit.add_argument("--instrument", required=True, choices=available_instruments())
    fit.add_argument("--camera", type=Path, required=True, help="camera.json with the intrinsics")
    fit.add_argument("--masks", type=Path, required=True, help="folder of per-frame masks 000000.png ...")
    fit.add_argument("--out", type=Path, required=True, help="where to write poses.json")
    fit.add_argument("--start", type=int, default=0)
    fit.add_argument("--end", type=int, default=None, help="one past the last frame (default: the video's end)")
    fit.add_argument("--device", default="cpu", help="torch device, e.g. cpu or cuda")
    fit.add_argument("--no-depth-calibration", action="store_true", help="report depths as fitted")
    fit.add_argument("--mask-edge", type=float, default=None, metavar="PX",
                     help="how far the masks' edges sit outside the tool's, pixels (default: what the note of "
                          "`segment` in the mask folder says, else 0)")
    fit.set_defaults(run=_fit)

    calibrate = commands.add_parser("calibrate-depth", help="fit and store z_gt = a z_est + b from synthetic episodes")
    calibrate.add_argument("--instrument", required=True, choices=available_instruments())
    calibrate.add_argument("--episodes", type=Path, nargs="+", required=True, help="episode folders with gt.json")
    calibrate.add_argument("--device", default="cpu")
    calibrate.add_argument("--out", type=Path, default=None,
                           help="where to write it (default: with the instrument, where fitting finds it)")
    calibrate.set_defaults(run=_calibrate)

    label = commands.add_parser("label", help="label a video end to end: masks, needle pose, poses, overlay")
    label.add_argument("video", type=Path)
    label.add_argument("--instrument", required=True, choices=available_instruments())
    label.add_argument("--task", required=True, help='what the surgeon does, e.g. "pick up the needle"')
    label.add_argument("--camera", type=Path, default=None,
                       help="camera.json with the intrinsics (default: estimated from a 60 degree field of view)")
    label.add_argument("--out", type=Path, required=True, help="the episode folder to write")
    label.add_argument("--start", type=int, default=0)
    label.add_argument("--end", type=int, default=None, help="one past the last frame (default: the video's end)")
    label.add_argument("--masks", type=Path, default=None,
                       help="use these masks (000000.png = frame START) instead of segmenting")
    label.add_argument("--device", default="cpu", help="torch device, e.g. cpu or cuda")
    label.add_argument("--no-depth-calibration", action="store_true", help="report depths as fitted")
    label.add_argument("--target", default=None, metavar="X,Y|auto",
                       help="with several instruments in view, the one to fit: a point on the first frame (pixels) "
                            "or 'auto' (the one visible longest); default: every tool pixel is the instrument")
    label.add_argument("--overwrite", action="store_true", help="replace the files of an existing episode folder")
    label.set_defaults(run=_label)

    add_commands(commands)
    add_export_commands(commands)
    for plugin in entry_points(group="surgvil_label.commands"):  # the service's commands, where installed
        plugin.load()(commands)

    demo = commands.add_parser("demo", help="write a demo episode (a synthetic needle-driver clip)")
    demo.add_argument("--out", type=Path, default=Path("data/demo"))
    demo.set_defaults(run=_demo)
    return parser


def _size(text: str) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 960x540, got {text!r}") from None
    return width, height


def _synth(args) -> int:
    from surgvil_label.synth import SynthConfig, synthesize_episode

    config = SynthConfig(
        instrument=args.instrument, frames=args.frames, seed=args.seed,
        width=args.size[0], height=args.size[1], fps=args.fps, needle=args.needle,
        tools=args.tools, camera_motion=args.camera_motion, cut_at=args.cut_at,
    )
    result = synthesize_episode(args.out_dir, config, progress=progress_bar("synth"), overwrite=args.overwrite)
    print(f"{result.path}: {result.frames} frames in {result.seconds:.1f} s ({result.frames / result.seconds:.1f} fps)")
    return 0


def _fit(args) -> int:
    from surgvil_label.pose.config import FitConfig
    from surgvil_label.pose.episode import fit_video, load_camera, write_poses

    check_device(args.device)
    document = fit_video(
        args.video, args.instrument, load_camera(args.camera), args.masks, start=args.start, end=args.end,
        config=FitConfig(device=args.device, mask_edge_px=args.mask_edge), calibrate_depth=not args.no_depth_calibration,
        progress=progress_bar("fit"),
    )
    write_poses(args.out, document)
    low = len(document["low_confidence_frames"])
    print(f"{args.out}: {len(document['frames'])} frames at {document['fit']['frames_per_second']:.1f} frames/s, "
          f"{low} low-confidence")
    return 0


def _label(args) -> int:
    from surgvil_label import pipeline
    from surgvil_label.pose.episode import load_camera

    check_device(args.device)
    if args.out.exists() and any(args.out.iterdir()) and not args.overwrite:
        raise ValueError(f"{args.out} exists and is not empty; choose another folder or pass --overwrite")
    camera = load_camera(args.camera) if args.camera else None
    if camera is None:
        print("label: no --camera given; intrinsics estimated from a 60 degree field of view", file=sys.stderr)
    poses = pipeline.label(args.out, args.video, args.instrument, args.task, camera, args.start, args.end, args.masks,
                           progress=_stage_progress(), device=args.device,
                           calibrate_depth=not args.no_depth_calibration, target=args.target)
    needle = json.loads((args.out / "needle.json").read_text())
    print(f"{args.out}: {len(poses['frames'])} frames labeled at {poses['fit']['frames_per_second']:.1f} frames/s, "
          f"{len(poses['low_confidence_frames'])} low-confidence; needle: "
          f"{'seen' if needle['needle'] else 'none (' + needle['reason'] + ')'}")
    return 0


def _stage_progress():
    """One display across the pipeline's stages: `label [3/5 fit] [###...] 12/60`."""
    from surgvil_label.pipeline import STAGES

    bars = {}

    def report(stage: str, done: int, total: int) -> None:
        if stage not in bars:
            bars[stage] = progress_bar(f"label [{STAGES.index(stage) + 1}/{len(STAGES)} {stage}]")
        bars[stage](done, total)

    return report


def _calibrate(args) -> int:
    from surgvil_label.pose.calibrate import calibrate_from_episodes

    check_device(args.device)
    path, report = calibrate_from_episodes(args.instrument, args.episodes, args.device, progress=progress_bar("calibrate"),
                                           out=args.out)
    print(f"{path}: a={report['a']:.4f} b={report['b'] * 1000:.2f} mm over {report['frames']} frames, "
          f"depth RMSE {report['rmse_before_m'] * 1000:.2f} -> {report['rmse_after_m'] * 1000:.2f} mm")
    return 0


def _demo(args) -> int:
    from surgvil_label.synth import SynthConfig, synthesize_episode

    result = synthesize_episode(args.out, SynthConfig(**DEMO), progress=progress_bar("demo"), overwrite=True)
    print(f"demo episode: {result.path.resolve()}")
    for name in ("video.mp4", "camera.json", "gt.json", "masks"):
        print(f"  {result.path / name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
