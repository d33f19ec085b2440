"""`surgvil-label train-segmenter` and `surgvil-label segment`: argument parsing and printing only.

`add_commands` registers both on the main CLI's subparsers.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from surgvil_label.terminal import check_device, progress_bar

DEFAULT_CACHE = Path("data/segment-frames")


def add_commands(subparsers) -> None:
    """Adds `train-segmenter` and `segment` to an argparse subparsers object."""
    train = subparsers.add_parser("train-segmenter", help="train the instrument/needle segmenter (or fine-tune it on your masks)")
    train.add_argument("--out", type=Path, required=True, help="checkpoint to write (NAME.safetensors, plus NAME.json)")
    train.add_argument("--steps", type=int, default=None, help="optimisation steps (default 4800, as the shipped one)")
    train.add_argument("--batch-size", type=int, default=16)
    train.add_argument("--lr", type=float, default=None, help="peak learning rate (default 2e-3, 5e-4 when fine-tuning)")
    train.add_argument("--episodes", type=int, default=None,
                       help="synthetic training episodes (default 1200; 0 with --user-data)")
    train.add_argument("--frames", type=Path, default=DEFAULT_CACHE, metavar="DIR",
                       help=f"cache of rendered synthetic frames, reused across runs (default {DEFAULT_CACHE})")
    train.add_argument("--user-data", type=Path, default=None, metavar="DIR",
                       help="your frames DIR/frames/NAME.png|jpg with masks DIR/masks/NAME.png (0, 1 or 255 tool, 2 needle)")
    train.add_argument("--init", type=Path, default=None, metavar="CKPT",
                       help="checkpoint to start from (default: the shipped one with --user-data, else none)")
    train.add_argument("--from-scratch", action="store_true", help="start from random weights even with --user-data")
    train.add_argument("--restart", action="store_true", help="ignore the saved state of an interrupted run")
    train.add_argument("--workers", type=int, default=2, help="processes rendering synthetic frames")
    train.add_argument("--threads", type=int, default=None,
                       help="torch threads (default: torch's; 1 is faster on a CPU shared with other work)")
    train.add_argument("--work-width", type=int, default=None, metavar="W",
                       help="width (px, a multiple of 32) frames are trained and segmented at "
                            "(default: the --init checkpoint's, else 320)")
    train.add_argument("--needle-offset", type=float, default=None, metavar="X",
                       help="added to the needle's logit (log-probability with the guided filter) when segmenting "
                            "(default: the --init checkpoint's, else 0)")
    train.add_argument("--guide-radius", type=int, default=None, metavar="R",
                       help="radius (px) of the guided filter that puts the upsampled masks on the frame's edges, "
                            "0 for none (default: the --init checkpoint's, else 0)")
    train.add_argument("--tool-edge", type=float, default=None, metavar="PX",
                       help="how far its tool masks' edges sit outside the tool's, as measured; the fit takes it back "
                            "(default: the --init checkpoint's, else 0)")
    train.add_argument("--flip-average", action=argparse.BooleanOptionalAction, default=None,
                       help="when segmenting, average each frame's logits with its mirror image's "
                            "(default: the --init checkpoint's, else off)")
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--device", default="cpu", help="torch device, e.g. cpu or cuda")
    train.set_defaults(run=_train)

    segment = subparsers.add_parser("segment", help="write per-frame tool/needle masks for a video")
    segment.add_argument("video", type=Path)
    segment.add_argument("--out", type=Path, required=True, help="folder for the masks 000000.png ...")
    segment.add_argument("--start", type=int, default=0)
    segment.add_argument("--end", type=int, default=None, help="one past the last frame (default: the video's end)")
    segment.add_argument("--checkpoint", type=Path, default=None, help="segmenter checkpoint (default: the shipped one)")
    segment.add_argument("--batch-size", type=int, default=8)
    segment.add_argument("--device", default="cpu", help="torch device, e.g. cpu or cuda")
    segment.add_argument("--precision", default="auto",
                         help="what the network computes in: auto, float32 or bfloat16 (default auto: bfloat16 "
                              "where the device has bfloat16 instructions, else float32)")
    segment.add_argument("--overwrite", action="store_true", help="replace OUT if it holds files")
    segment.set_defaults(run=_segment)


def _train(args) -> int:
    from surgvil_label.segment.model import SHIPPED
    from surgvil_label.segment.train import TrainConfig, train_segmenter

    check_device(args.device)
    init = args.init
    if init is None and args.user_data is not None and not args.from_scratch:
        init = SHIPPED
    steps = {} if args.steps is None else {"steps": args.steps}
    config = TrainConfig(**steps, batch_size=args.batch_size, lr=args.lr, episodes=args.episodes,
                         seed=args.seed, workers=args.workers, threads=args.threads)
    report = train_segmenter(args.out, config, cache=args.frames, user_data=args.user_data, init=init,
                             work_width=args.work_width, needle_offset=args.needle_offset,
                             guide_radius=args.guide_radius, tool_edge_px=args.tool_edge,
                             flip_average=args.flip_average, device=args.device, restart=args.restart,
                             log=lambda line: print(line, flush=True))
    print(f"{args.out}: {report['trained']['train']['steps']} steps in {report['trained']['seconds']:.0f} s")
    return 0


def _segment(args) -> int:
    from surgvil_label.segment.infer import segment_video

    check_device(args.device)
    result = segment_video(args.video, args.out, args.start, args.end, checkpoint=args.checkpoint, device=args.device,
                           batch_size=args.batch_size, precision=args.precision, progress=progress_bar("segment"),
                           overwrite=args.overwrite)
    print(f"{result.path}: {result.frames} masks in {result.seconds:.1f} s ({result.frames / result.seconds:.1f} frames/s)")
    return 0
