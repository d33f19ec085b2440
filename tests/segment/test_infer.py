import json
import re

import cv2
import numpy as np
import pytest
import torch

from surgvil_label.cli import main
from surgvil_label.labels import SEGMENTER_NOTE
from surgvil_label.segment.data import read_episode
from surgvil_label.segment.infer import compute_dtype, for_inference, segment_frames, working_logits
from surgvil_label.segment.model import SHIPPED, Segmenter, SegmenterConfig, load_segmenter
from surgvil_label.segment.train import iou_per_class


@pytest.fixture(scope="module")
def model():
    return for_inference(load_segmenter())


def test_inference_copy_gives_the_same_logits():
    torch.manual_seed(0)
    model = Segmenter().eval()
    for module in model.modules():  # non-trivial norms, so the folding is exercised
        if isinstance(module, torch.nn.BatchNorm2d):
            module.running_mean.uniform_(-1, 1)
            module.running_var.uniform_(0.5, 2)
    x = torch.rand(2, 3, 64, 96) * 255
    with torch.inference_mode():
        assert torch.allclose(for_inference(model, "float32")(x), model(x), atol=1e-4)


def test_bfloat16_inference_labels_nearly_every_pixel_as_float32_does(synth_episode):
    episode = synth_episode(instrument="lnd", seed=800503, frames=2, width=960, height=540, needle=True)
    images = read_episode(episode).images
    precise, lowered = (for_inference(load_segmenter(), precision) for precision in ("float32", "bfloat16"))
    assert (precise.compute_dtype, lowered.compute_dtype) == (torch.float32, torch.bfloat16)
    x = torch.rand(1, 3, 64, 96) * 255
    with torch.inference_mode():
        assert lowered(x).dtype == torch.float32
    labels = [np.stack(list(segment_frames(model, images))) for model in (precise, lowered)]
    assert (labels[0] == labels[1]).mean() > 0.998
    assert iou_per_class(labels[1], labels[0])["tool"] > 0.98


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_labels_nearly_every_pixel_as_the_cpu_does(synth_episode):
    episode = synth_episode(instrument="mcs", seed=800503, frames=2, width=960, height=540, needle=True)
    images = read_episode(episode).images
    on_cpu, on_gpu = (np.stack(list(segment_frames(for_inference(load_segmenter(device=device)), images)))
                      for device in ("cpu", "cuda"))
    assert (on_cpu == on_gpu).mean() > 0.998


def test_flip_averaged_logits_mirror_with_the_frame():
    torch.manual_seed(0)
    model = for_inference(Segmenter(SegmenterConfig(flip_average=True)).eval(), "float32")
    x = torch.rand(1, 3, 64, 96) * 255
    with torch.inference_mode():
        averaged, of_mirror = working_logits(model, x), working_logits(model, x.flip(-1))
        torch.testing.assert_close(of_mirror, averaged.flip(-1), atol=1e-4, rtol=0)
        torch.testing.assert_close(averaged, (model(x) + model(x.flip(-1)).flip(-1)) / 2)
        model.config = SegmenterConfig(flip_average=False)
        assert not torch.allclose(working_logits(model, x.flip(-1)), working_logits(model, x).flip(-1), atol=1e-4)


def test_auto_precision_is_bfloat16_only_where_the_cpu_computes_it():
    native = torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported()
    assert compute_dtype("auto", torch.device("cpu")) == (torch.bfloat16 if native else torch.float32)
    assert compute_dtype("float32", torch.device("cpu")) == torch.float32
    with pytest.raises(ValueError, match="precision must be one of auto, float32, bfloat16, got 'half'"):
        compute_dtype("half", torch.device("cpu"))


@pytest.mark.parametrize("instrument, seed", [("lnd", 800500), ("mcs", 800501)])
def test_shipped_checkpoint_finds_the_tool_in_a_held_out_episode(synth_episode, model, instrument, seed):
    episode = synth_episode(instrument=instrument, seed=seed, frames=4, width=960, height=540, needle=True)
    frames = read_episode(episode)
    predicted = np.stack(list(segment_frames(model, frames.images, batch_size=4)))
    assert predicted.shape == frames.labels.shape and predicted.dtype == np.uint8
    assert iou_per_class(predicted, frames.labels)["tool"] >= 0.8


def test_segment_writes_one_mask_per_frame_of_the_range(synth_episode, tmp_path, capsys):
    episode = synth_episode(instrument="mcs", seed=800502, frames=8)
    out = tmp_path / "masks"
    assert main(["segment", str(episode / "video.mp4"), "--out", str(out), "--start", "2", "--end", "7"]) == 0
    masks = sorted(out.glob("*.png"))
    assert [p.name for p in masks] == [f"{i:06d}.png" for i in range(5)]
    labels = np.stack([cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in masks])
    assert labels.shape == (5, 180, 320) and labels.dtype == np.uint8
    assert set(np.unique(labels)) <= {0, 1, 2} and (labels == 1).any()
    truth = np.stack([cv2.imread(str(episode / "masks" / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED) for i in range(2, 7)])
    assert iou_per_class(labels, truth)["tool"] > 0.5  # frame i of the range is video frame start + i
    captured = capsys.readouterr()
    assert "5 masks" in captured.out and "segment: 5/5 frames" in captured.err
    # The note tells the fit how far the shipped segmenter's tool edges sit out.
    note = json.loads((out / SEGMENTER_NOTE).read_text())
    assert note == {"checkpoint": SHIPPED.name, "tool_edge_px": load_segmenter().config.tool_edge_px}


@pytest.mark.parametrize("args, message", [
    (["--start", "5", "--end", "99"], r"frame range \[5, 99\) is outside its 8 frames"),
    (["--start", "4", "--end", "4"], r"frame range \[4, 4\)"),
    (["--checkpoint", "nowhere.safetensors"], "checkpoint not found"),
    (["--device", "nodevice"], "is not usable here"),
    (["--precision", "half"], "precision must be one of auto, float32, bfloat16"),
])
def test_bad_segment_input_exits_2_with_the_reason(synth_episode, tmp_path, capsys, args, message):
    episode = synth_episode(instrument="mcs", seed=800502, frames=8)
    out = tmp_path / "masks"
    assert main(["segment", str(episode / "video.mp4"), "--out", str(out), *args]) == 2
    err = capsys.readouterr().err
    assert "surgvil-label segment: error:" in err
    assert re.search(message, err), err
    assert not out.exists()


def test_unreadable_video_is_refused(tmp_path, capsys):
    video = tmp_path / "clip.mp4"
    video.write_bytes(b"not a video")
    assert main(["segment", str(video), "--out", str(tmp_path / "masks")]) == 2
    assert "clip.mp4: not a readable video" in capsys.readouterr().err


def test_existing_mask_folder_is_kept(synth_episode, tmp_path, capsys):
    episode = synth_episode(instrument="mcs", seed=800502, frames=8)
    out = tmp_path / "masks"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    assert main(["segment", str(episode / "video.mp4"), "--out", str(out)]) == 2
    assert "exists and is not empty" in capsys.readouterr().err
    assert (out / "keep.txt").read_text() == "mine"
