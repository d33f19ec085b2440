import json
import subprocess
import sys
from pathlib import Path

import pytest

CLI = [sys.executable, "-m", "surgvil_label.cli"]


def run(*args, cwd=None):
    return subprocess.run([*CLI, *args], capture_output=True, text=True, cwd=cwd, timeout=300)


def test_synth_writes_an_episode(tmp_path):
    out = tmp_path / "ep"
    result = run("synth", str(out), "--instrument", "mcs", "--frames", "5", "--seed", "3",
                 "--size", "160x96", "--fps", "25", "--needle")
    assert result.returncode == 0, result.stderr
    assert "5 frames" in result.stdout and "5/5 frames" in result.stderr
    gt = json.loads((out / "gt.json").read_text())
    assert gt["instrument"] == "mcs" and gt["fps"] == 25.0 and len(gt["frames"]) == 5
    assert gt["needle"] is not None and gt["synthetic"]["seed"] == 3
    assert len(list((out / "masks").glob("*.png"))) == 5


@pytest.mark.parametrize(
    "args, message",
    [
        (["--size", "99"], "expected WIDTHxHEIGHT"),
        (["--size", "161x96"], "size must be even"),
        (["--instrument", "hook"], "invalid choice: 'hook'"),
        (["--frames", "0"], "frames must be >= 1"),
    ],
)
def test_synth_bad_input_exits_2_with_the_reason(tmp_path, args, message):
    result = run("synth", str(tmp_path / "ep"), *args)
    assert result.returncode == 2
    assert message in result.stderr
    assert not (tmp_path / "ep").exists()


@pytest.mark.slow
def test_demo_prints_where_the_episode_is(tmp_path):
    result = run("demo", "--out", str(tmp_path / "demo"))
    assert result.returncode == 0, result.stderr
    assert f"demo episode: {tmp_path / 'demo'}" in result.stdout
    assert (tmp_path / "demo" / "video.mp4").stat().st_size > 10_000
    assert Path(tmp_path / "demo" / "gt.json").exists()
