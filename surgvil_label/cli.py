"""`surgvil-label ...`: the pipeline on one machine, no service needed."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from surgvil_label.instruments import available_instruments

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
    synth.add_argument("--overwrite", action="store_true", help="replace OUT_DIR if it holds files")
    synth.set_defaults(run=_synth)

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
    )
    result = synthesize_episode(args.out_dir, config, progress=_progress_bar("synth"), overwrite=args.overwrite)
    print(f"{result.path}: {result.frames} frames in {result.seconds:.1f} s ({result.frames / result.seconds:.1f} fps)")
    return 0


def _demo(args) -> int:
    from surgvil_label.synth import SynthConfig, synthesize_episode

    result = synthesize_episode(args.out, SynthConfig(**DEMO), progress=_progress_bar("demo"), overwrite=True)
    print(f"demo episode: {result.path.resolve()}")
    for name in ("video.mp4", "camera.json", "gt.json", "masks"):
        print(f"  {result.path / name}")
    return 0


def _progress_bar(label: str):
    """A bar redrawn in place on a terminal; one line per tenth of the work in a log."""
    tty = sys.stderr.isatty()

    def report(done: int, total: int) -> None:
        if tty:
            filled = 30 * done // total
            bar = f"[{'#' * filled}{'.' * (30 - filled)}]"
            print(f"\r{label} {bar} {done}/{total} frames", end="\n" if done == total else "", file=sys.stderr, flush=True)
        elif done == total or done % max(total // 10, 1) == 0:
            print(f"{label}: {done}/{total} frames", file=sys.stderr, flush=True)

    return report


if __name__ == "__main__":
    sys.exit(main())
