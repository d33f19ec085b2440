import kornia
import pytest
import torch

from surgvil_label.segment.edges import guided_filter


def test_guided_filter_matches_kornias():
    torch.manual_seed(0)
    guide, source = torch.rand(2, 1, 20, 30), torch.rand(2, 3, 20, 30)
    for radius, eps in ((1, 0.01), (2, 0.001)):
        expected = kornia.filters.guided_blur(guide, source, 2 * radius + 1, eps, border_type="replicate")
        assert torch.allclose(guided_filter(guide, source, radius, eps), expected, atol=1e-5)


def test_a_blurred_edge_steps_where_the_frame_does():
    # The frame steps from dark to bright between columns 9 and 10; the coarse probability
    # ramps across several columns and crosses 0.5 a third of a pixel past column 10.
    columns = torch.arange(24.0)
    guide = (columns >= 10).float().expand(1, 1, 8, 24)
    source = torch.sigmoid((columns - 10.3) / 1.5).expand(1, 1, 8, 24)
    assert int((source[0, 0, 0] > 0.5).float().argmax()) == 11
    filtered = guided_filter(guide, source, radius=1, eps=0.01)
    assert int((filtered[0, 0, 0] > 0.5).float().argmax()) == 10


def test_channels_that_sum_to_one_still_do():
    torch.manual_seed(1)
    guide, source = torch.rand(1, 1, 16, 16), torch.rand(1, 3, 16, 16).softmax(dim=1)
    assert torch.allclose(guided_filter(guide, source, 1, 0.01).sum(dim=1), torch.ones(1, 16, 16), atol=1e-5)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_gives_the_cpu_result():
    guide, source = torch.rand(1, 1, 32, 32), torch.rand(1, 2, 32, 32)
    on_gpu = guided_filter(guide.cuda(), source.cuda(), 1, 0.01).cpu()
    assert torch.allclose(on_gpu, guided_filter(guide, source, 1, 0.01), atol=1e-5)
