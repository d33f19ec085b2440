"""export_dataset's contract: the manifest, atomic output, clear errors; and `surgvil-label export`."""

import hashlib
import json
import shutil

import numpy as np
import pyarrow.parquet as pq
import pytest

from surgvil_label.cli import main
from surgvil_label.export import ExportConfig, export_dataset


def test_the_manifest_lists_episodes_config_version_and_every_files_checksum(gt_episode, tmp_path):
    calls = []
    manifest = export_dataset([gt_episode], tmp_path / "ds", "lerobot", config=ExportConfig(speed=1.0),
                              progress=lambda done, total: calls.append((done, total)))
    assert calls[-1] == (13, 13) and len(calls) == 13
    assert manifest["total_frames"] == 13 and manifest["episodes"][0]["frames"] == 13
    assert manifest["episodes"][0]["task"] == "hand over the needle"
    assert manifest["config"] == {"speed": 1.0, "crf": 20, "camera_motion": "split", "min_frames": 10}
    assert manifest["software"]["name"] == "surgvil-label"
    assert (manifest["episodes"][0]["part"], manifest["episodes"][0]["parts"]) == (0, 1)
    files = {str(p.relative_to(tmp_path / "ds")) for p in (tmp_path / "ds").rglob("*") if p.is_file()}
    assert set(manifest["files"]) == files - {"manifest.json"}
    for name, entry in manifest["files"].items():
        assert hashlib.sha256((tmp_path / "ds" / name).read_bytes()).hexdigest() == entry["sha256"]
    assert json.loads((tmp_path / "ds" / "manifest.json").read_text()) == manifest
    assert [p.name for p in tmp_path.iterdir()] == ["ds"]  # no staging folder left behind


def test_speed_one_keeps_every_frame_and_its_pose(gt_episode, tmp_path):
    export_dataset([gt_episode], tmp_path / "ds", "lerobot", config=ExportConfig(speed=1.0))
    state = np.array(pq.read_table(tmp_path / "ds/data/chunk-000/file-000.parquet")["observation.state"].to_pylist())
    gt = json.loads((gt_episode / "poses.json").read_text())["frames"]
    assert len(state) == 13
    assert np.allclose(state[:, :3], [np.array(f["T_camera_tool"])[:3, 3] for f in gt], atol=1e-6)


def test_a_failed_export_leaves_nothing_behind(gt_episode, tmp_path, monkeypatch):
    from surgvil_label.export import dataset

    def broken(root, *args):
        (root / "meta").mkdir()
        (root / "meta/info.json").write_text("{}")
        raise RuntimeError("disk full")

    monkeypatch.setitem(dataset.WRITERS, "lerobot", broken)
    with pytest.raises(RuntimeError, match="disk full"):
        export_dataset([gt_episode], tmp_path / "ds", "lerobot")
    assert list(tmp_path.iterdir()) == []


def test_every_episode_is_checked_before_anything_is_written(gt_episode, tmp_path):
    unlabeled = tmp_path / "unlabeled"
    shutil.copytree(gt_episode, unlabeled)
    (unlabeled / "poses.json").unlink()
    with pytest.raises(ValueError, match=r"unlabeled: no poses.json; run `surgvil-label label`"):
        export_dataset([gt_episode, unlabeled], tmp_path / "ds", "gr00t")
    assert not (tmp_path / "ds").exists()


@pytest.mark.parametrize("args, message", [
    (["--format", "lerobot"], "no poses.json; run `surgvil-label label` on this episode first"),
    (["--format", "gr00t", "--speed", "0"], "speed factor must be within"),
    (["--format", "tfrecord"], "invalid choice: 'tfrecord'"),
    (["--format", "lerobot", "--camera-motion", "zigzag"], "invalid choice: 'zigzag'"),
    (["--format", "lerobot", "--min-frames", "1"], "min_frames must be a whole number of source frames"),
])
def test_export_cli_errors_are_one_line_with_what_to_do(gt_episode, tmp_path, capsys, args, message):
    unlabeled = tmp_path / "ep"
    shutil.copytree(gt_episode, unlabeled)
    (unlabeled / "poses.json").unlink()
    assert run_cli(["export", str(unlabeled), "--out", str(tmp_path / "ds"), *args]) == 2
    err = capsys.readouterr().err
    assert message in err
    assert not (tmp_path / "ds").exists()


def test_export_cli_refuses_a_used_folder_and_writes_with_a_progress_bar(gt_episode, tmp_path, capsys):
    used = tmp_path / "used"
    used.mkdir()
    (used / "notes.txt").write_text("keep")
    assert main(["export", str(gt_episode), "--format", "gr00t", "--out", str(used)]) == 2
    assert "exists and is not empty; choose another folder or pass --overwrite" in capsys.readouterr().err
    assert (used / "notes.txt").read_text() == "keep"
    assert main(["export", str(gt_episode), "--format", "gr00t", "--out", str(tmp_path / "ds")]) == 0
    out, err = capsys.readouterr()
    assert "1 episodes, 11 frames (gr00t, speed x1.2, camera motion: split)" in out and "export gr00t: 11/11 frames" in err
    assert (tmp_path / "ds/meta/modality.json").exists()


def run_cli(args):
    """main()'s exit code, argparse's usage errors (SystemExit) included."""
    try:
        return main(args)
    except SystemExit as e:
        return e.code
