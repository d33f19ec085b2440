import cv2
import numpy as np
import pytest
import torch

from surgvil_label.segment import data
from surgvil_label.segment.model import Segmenter, SegmenterConfig, checkpoint_info, load_segmenter, save_segmenter
from surgvil_label.segment.train import TrainConfig, segmentation_loss, state_path, train_segmenter

TINY = SegmenterConfig(work_width=128)
QUICK = dict(batch_size=4, crop=(64, 128), episodes=0, val_episodes=0, warmup=1, lr=3e-3, log_every=1, threads=1)


@pytest.fixture(scope="module")
def user_dir(synth_episode, tmp_path_factory):
    """A user-data folder (frames/*.png, masks/*.png with 255 for tool) made from a synthetic episode."""
    episode = synth_episode(instrument="lnd", needle=True, seed=900001, frames=8)
    frames = data.read_episode(episode)
    root = tmp_path_factory.mktemp("user")
    (root / "frames").mkdir()
    (root / "masks").mkdir()
    for i, (image, labels) in enumerate(zip(frames.images, frames.labels)):
        cv2.imwrite(str(root / "frames" / f"f{i}.png"), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(root / "masks" / f"f{i}.png"), np.where(labels == 1, 255, labels).astype(np.uint8))
    return root


def fixed_loss(checkpoint, frames: data.FrameSet) -> float:
    model = load_segmenter(checkpoint)
    x = torch.from_numpy(frames.images[:, :64]).permute(0, 3, 1, 2).float()
    with torch.inference_mode():
        return segmentation_loss(model(x), torch.from_numpy(frames.labels[:, :64]).long()).item()


def test_loss_is_near_zero_for_confident_right_answers():
    labels = torch.randint(0, 3, (2, 32, 32))
    logits = torch.nn.functional.one_hot(labels, 3).permute(0, 3, 1, 2).float() * 30
    assert segmentation_loss(logits, labels).item() < 1e-3
    assert segmentation_loss(-logits, labels).item() > 1.0


def test_user_masks_read_255_as_tool(user_dir):
    frames = data.user_frames(user_dir, 128)
    assert frames.images.shape == (8, 72, 128, 3) and frames.labels.shape == (8, 72, 128)
    assert set(np.unique(frames.labels)) == {0, 1, 2}


def test_training_on_user_frames_lowers_the_loss(user_dir, tmp_path):
    start = tmp_path / "init.safetensors"
    torch.manual_seed(0)
    save_segmenter(Segmenter(TINY), start, {})
    out = tmp_path / "tuned.safetensors"
    report = train_segmenter(out, TrainConfig(steps=40, **QUICK), user_data=user_dir, init=start, log=lambda _: None)
    frames = data.user_frames(user_dir, 128)
    assert fixed_loss(out, frames) < 0.8 * fixed_loss(start, frames)
    trained = checkpoint_info(out)["trained"]
    assert trained["user_data"]["train_frames"] == 7 and trained["user_data"]["val_frames"] == 1
    assert report["trained"]["init"] == str(start) and not state_path(out).exists()


def test_fine_tuning_at_another_width_trains_and_runs_there_and_keeps_the_init_history(user_dir, tmp_path):
    start = tmp_path / "init.safetensors"
    save_segmenter(Segmenter(TINY), start, {"trained": {"steps": "earlier run"}})
    out = tmp_path / "wider.safetensors"
    train_segmenter(out, TrainConfig(steps=2, **QUICK), user_data=user_dir, init=start, work_width=160,
                    needle_offset=-1.5, guide_radius=1, tool_edge_px=0.25, flip_average=True, log=lambda _: None)
    info = checkpoint_info(out)
    assert info["config"]["needle_offset"] == -1.5 and info["config"]["guide_radius"] == 1
    assert info["config"]["tool_edge_px"] == 0.25 and info["config"]["flip_average"] is True
    assert info["config"]["work_width"] == 160 and load_segmenter(out).config.work_size(960, 540) == (160, 90)
    assert info["init_trained"]["config"]["work_width"] == 128
    assert info["init_trained"]["trained"] == {"steps": "earlier run"}


class Interrupt(Exception):
    pass


def test_an_interrupted_run_resumes_from_its_saved_step(user_dir, tmp_path):
    out = tmp_path / "seg.safetensors"
    config = TrainConfig(steps=8, save_every=3, **QUICK)

    def stop_at_step_5(line):
        if line.startswith("step 5/"):
            raise Interrupt

    torch.manual_seed(0)
    with pytest.raises(Interrupt):
        train_segmenter(out, config, model_config=TINY, user_data=user_dir, log=stop_at_step_5)
    assert state_path(out).exists() and not out.exists()
    lines = []
    train_segmenter(out, config, model_config=TINY, user_data=user_dir, log=lines.append)
    assert lines[0] == f"resuming from step 3 ({state_path(out)})"
    assert lines[1].startswith("step 4/8")
    assert out.exists() and not state_path(out).exists()


def test_synthetic_frames_are_cached_and_reused(tmp_path):
    seeds = data.TRAIN_SEEDS[:1]
    first = data.synthetic_frames(tmp_path, seeds, 2, 128, workers=1)
    cached = tmp_path / "w128-f2" / f"{seeds[0]}.npz"
    stamp = cached.stat().st_mtime_ns
    again = data.synthetic_frames(tmp_path, seeds, 2, 128, workers=1)
    assert cached.stat().st_mtime_ns == stamp
    assert first.images.shape == (2, 72, 128, 3) and np.array_equal(first.labels, again.labels)


def test_episode_configs_cover_both_instruments_and_needles():
    configs = [data.episode_config(s, 4, 320) for s in data.TRAIN_SEEDS[:60]]
    assert {c.instrument for c in configs} == {"lnd", "mcs"}
    assert {c.needle for c in configs} == {True, False}
    assert {c.width for c in configs} >= {320, 640, 960}


@pytest.mark.parametrize("problem, message", [
    ("value", r"label values \[7\] not allowed"), ("missing", "missing or unreadable"), ("size", "must match"),
])
def test_bad_user_masks_name_the_file(user_dir, tmp_path, problem, message):
    bad = tmp_path / "bad"
    (bad / "masks").mkdir(parents=True)
    image = cv2.imread(str(user_dir / "frames" / "f0.png"))
    (bad / "frames").mkdir()
    cv2.imwrite(str(bad / "frames" / "a.png"), image)
    mask = np.zeros(image.shape[:2] if problem != "size" else (10, 10), np.uint8)
    mask[0, 0] = 7 if problem == "value" else 0
    if problem != "missing":
        cv2.imwrite(str(bad / "masks" / "a.png"), mask)
    with pytest.raises(ValueError, match=message):
        data.user_frames(bad, 128)


def test_no_frames_is_refused(tmp_path):
    with pytest.raises(ValueError, match="no .png/.jpg frames"):
        data.user_frames(tmp_path, 128)
