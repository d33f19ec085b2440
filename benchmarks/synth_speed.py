"""Frames per second of synthetic episode generation (render, composite, encode, write).

    python benchmarks/synth_speed.py [--frames 60] [--size 960x540]
"""

import argparse
import tempfile
from pathlib import Path

from surgvil_label.synth import SynthConfig, synthesize_episode


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--size", default="960x540")
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    print(f"synthetic episode generation, {width}x{height}, {args.frames} frames each")
    with tempfile.TemporaryDirectory() as tmp:
        for instrument, needle in (("lnd", False), ("lnd", True), ("mcs", False)):
            config = SynthConfig(instrument=instrument, frames=args.frames, width=width, height=height, needle=needle, seed=1)
            result = synthesize_episode(Path(tmp) / f"{instrument}-{needle}", config)
            label = f"{instrument}{' + needle' if needle else ''}"
            print(f"  {label:14s} {result.frames / result.seconds:6.1f} frames/s  ({result.seconds:.1f} s, set-up included)")


if __name__ == "__main__":
    main()
