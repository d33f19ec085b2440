"""What the command-line tools share: progress on stderr and a check of the torch device."""

from __future__ import annotations

import sys


def progress_bar(label: str):
    """f(done, total): a bar redrawn in place on a terminal; one line per tenth of the work in a log."""
    tty = sys.stderr.isatty()

    def report(done: int, total: int) -> None:
        if tty:
            filled = 30 * done // max(total, 1)
            bar = f"[{'#' * filled}{'.' * (30 - filled)}]"
            print(f"\r{label} {bar} {done}/{total} frames", end="\n" if done == total else "", file=sys.stderr, flush=True)
        elif done == total or done % max(total // 10, 1) == 0:
            print(f"{label}: {done}/{total} frames", file=sys.stderr, flush=True)

    return report


def check_device(device: str) -> None:
    """A ValueError naming the device when torch cannot use it here."""
    import torch

    try:
        torch.empty(0, device=device)
    except (RuntimeError, AssertionError) as e:
        raise ValueError(f"device {device!r} is not usable here ({str(e).splitlines()[0]}); use --device cpu") from None
