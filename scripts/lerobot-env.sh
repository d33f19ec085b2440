#!/usr/bin/env bash
# Builds the stock `lerobot` package's own virtual environment for the loader test
# (tests/export/test_lerobot_loader.py) and prints its python. Installs once: a stamp
# holding this file's package list makes later runs return at once.
#
#   scripts/lerobot-env.sh [VENV]        (default build/lerobot-venv, which git ignores)
#
# lerobot 0.4.4 is the newest release for Python 3.11 and reads LeRobot v3.0 datasets.
# Its declared requirements would pull a CUDA torch < 2.11 (GBs) plus robot and training
# extras that LeRobotDataset never imports, so it is installed without its dependencies
# and given the ones its dataset reader imports:
#   torch 2.13.0    the CPU wheel on this machine's disk (lerobot declares < 2.11, the
#                   dataset code runs on 2.13: the test checks values, not just imports)
#   torchcodec 0.13 its default video decoder; 0.13 is the release built for torch 2.13,
#                   and it uses the system FFmpeg (scripts/system-deps.sh installs it)
#   torchvision     a stand-in (below): PyPI's wheels are CUDA builds that fail to import
#                   beside CPU torch, and the CPU wheels live off PyPI. lerobot.datasets
#                   imports torchvision at module level but, with torchcodec decoding and
#                   no image features, calls nothing in it; the stand-in raises if it is.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${1:-build/lerobot-venv}"
PYTHON="${PYTHON:-python3.11}"
PACKAGES=(torch==2.13.0 "datasets>=4,<5" "huggingface-hub>=0.34.2,<0.36" "av>=15,<16" "pandas<3" pyarrow
          draccus==0.10.0 "packaging>=24.2,<26" jsonlines pillow accelerate)
NO_DEPS=(lerobot==0.4.4 torchcodec==0.13.0)
WANT="${PACKAGES[*]} | ${NO_DEPS[*]} | standin-1"
STAMP="$VENV/.lerobot-stamp"

if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$WANT" ] && [ -x "$VENV/bin/python" ]; then
    echo "$(cd "$VENV" && pwd)/bin/python"
    exit 0
fi
echo "lerobot-env: installing lerobot 0.4.4 into $VENV (once; ~1.2 GB, mostly torch)" >&2
rm -rf "$VENV"
"$PYTHON" -m venv "$VENV"
PIP=("$VENV/bin/pip" install -q --disable-pip-version-check -c constraints.txt)
"${PIP[@]}" "${PACKAGES[@]}" >&2
"${PIP[@]}" --no-deps "${NO_DEPS[@]}" >&2

SITE="$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
mkdir -p "$SITE/torchvision/transforms"
cat > "$SITE/torchvision/__init__.py" <<'PY'
"""Stand-in for torchvision, written by surgvil-label's scripts/lerobot-env.sh (see there)."""
from torchvision import transforms  # noqa: F401  (lerobot.datasets.utils imports it)

__version__ = "0.0.0+surgvil.standin"


def __getattr__(name):
    raise ImportError(f"torchvision.{name}: this environment has a torchvision stand-in; lerobot must decode "
                      "video with torchcodec (video_backend='torchcodec')")
PY
cat > "$SITE/torchvision/transforms/__init__.py" <<'PY'
"""Stand-in (see torchvision/__init__.py)."""


class ToTensor:
    def __init__(self):
        raise ImportError("torchvision.transforms.ToTensor: stand-in; this environment reads no image features")
PY
"$VENV/bin/python" -c "from lerobot.datasets.lerobot_dataset import LeRobotDataset; import torchcodec.decoders" >&2
echo "$WANT" > "$STAMP"
echo "$(cd "$VENV" && pwd)/bin/python"
