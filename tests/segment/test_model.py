import subprocess
import sys

import pytest
import torch

from surgvil_label.segment.model import Segmenter, SegmenterConfig, checkpoint_info, load_segmenter, save_segmenter


def test_logits_have_one_channel_per_class_at_input_size():
    model = Segmenter().eval()
    with torch.inference_mode():
        logits = model(torch.rand(2, 3, 64, 96) * 255)
    assert logits.shape == (2, 3, 64, 96)
    assert torch.isfinite(logits).all()


def test_input_not_a_multiple_of_32_is_refused():
    with pytest.raises(ValueError, match="multiples of 32"):
        Segmenter()(torch.zeros(1, 3, 60, 96))


def test_checkpoint_is_small_and_round_trips(tmp_path):
    model = Segmenter(SegmenterConfig(width_mult=0.5)).eval()
    assert sum(p.numel() for p in model.parameters()) < 2_500_000
    path = tmp_path / "seg.safetensors"
    save_segmenter(model, path, {"trained": {"steps": 0}})
    assert path.stat().st_size < 10 * 2**20
    assert checkpoint_info(path)["config"] == model.config.to_dict()
    loaded = load_segmenter(path)
    x = torch.rand(1, 3, 64, 64) * 255
    with torch.inference_mode():
        assert torch.equal(loaded(x), model(x))


def test_missing_or_corrupt_checkpoint_says_what_to_do(tmp_path):
    with pytest.raises(ValueError, match="checkpoint not found"):
        load_segmenter(tmp_path / "none.safetensors")
    path = tmp_path / "bad.safetensors"
    save_segmenter(Segmenter(), path, {})
    path.write_bytes(b"not weights")
    with pytest.raises(ValueError, match="not a segmenter checkpoint"):
        load_segmenter(path)


@pytest.mark.parametrize("field, value, message", [
    ("width_mult", 2.0, "width_mult"), ("work_width", 300, "multiple of 32"), ("decoder_channels", (8, 8), "5 positive"),
    ("needle_offset", float("nan"), "needle_offset"), ("needle_offset", 50.0, "needle_offset"),
    ("guide_radius", -1, "guide_radius"), ("guide_eps", 0.0, "guide_eps"), ("tool_edge_px", 2.0, "tool_edge_px"),
])
def test_config_rejects_bad_values(field, value, message):
    with pytest.raises(ValueError, match=message):
        SegmenterConfig(**{field: value})


def test_work_size_keeps_the_aspect():
    assert SegmenterConfig(work_width=320).work_size(960, 540) == (320, 180)
    assert SegmenterConfig(work_width=320).work_size(640, 480) == (320, 240)


def test_the_needle_offset_moves_only_marginal_needle_pixels():
    # Per pixel: a clear needle, a needle 1 logit ahead of the tool, a clear background.
    logits = torch.tensor([[0.0, 0.0, 5.0], [0.0, 2.0, 3.0], [4.0, 0.0, 1.0]]).T.reshape(1, 3, 1, 3)
    assert SegmenterConfig().labels(logits).tolist() == [[[2, 2, 0]]]
    assert SegmenterConfig(needle_offset=-3.0).labels(logits).tolist() == [[[2, 1, 0]]]


def test_labels_are_the_argmax_after_the_offset_ties_to_the_lower_class():
    logits = torch.randn(2, 3, 8, 8)
    logits[0, :, 0, 0] = 1.0  # a three-way tie
    logits[1, :, 0, 0] = torch.tensor([0.0, 2.0, 3.0])  # the needle ties the tool once offset
    expected = (logits + torch.tensor([0.0, 0.0, -1.0])[:, None, None]).argmax(dim=1)
    assert torch.equal(SegmenterConfig(needle_offset=-1.0).labels(logits), expected.to(torch.uint8))


def test_a_config_saved_without_a_needle_offset_guided_filter_edge_or_flip_loads_with_none():
    config = SegmenterConfig(needle_offset=-3.0, guide_radius=2, guide_eps=0.03, tool_edge_px=0.3, flip_average=True)
    older = {k: v for k, v in config.to_dict().items()
             if k not in ("needle_offset", "guide_radius", "guide_eps", "tool_edge_px", "flip_average")}
    assert SegmenterConfig.from_dict(older).needle_offset == 0.0
    assert SegmenterConfig.from_dict(older).guide_radius == 0
    assert SegmenterConfig.from_dict(older).tool_edge_px == 0.0
    assert SegmenterConfig.from_dict(older).flip_average is False
    assert SegmenterConfig.from_dict(config.to_dict()) == config


def test_package_import_loads_no_torch_until_a_name_is_used():
    code = ("import sys, surgvil_label.segment as s; assert 'torch' not in sys.modules; "
            "s.segment_video; assert 'torch' in sys.modules")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
