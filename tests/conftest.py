import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")


def pytest_collection_modifyitems(config, items):
    """GPU tests run only where CUDA is available."""
    try:
        import torch

        has_cuda = torch.cuda.is_available()
    except ImportError:
        has_cuda = False
    if has_cuda:
        return
    skip = pytest.mark.skip(reason="needs a CUDA device")
    for item in items:
        if "gpu" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def synth_episode(tmp_path_factory):
    """Factory of small synthetic episodes, each generated once per test session."""
    from surgvil_label.synth import SynthConfig, synthesize_episode

    made = {}

    def make(**overrides):
        config = SynthConfig(**{"frames": 24, "width": 320, "height": 180, "border_occlusion": False, **overrides})
        if config not in made:
            out = tmp_path_factory.mktemp("episode") / "ep"
            synthesize_episode(out, config)
            made[config] = out
        return made[config]

    return make
