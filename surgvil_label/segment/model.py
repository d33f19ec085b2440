"""U-Net with a MobileNetV2 encoder (plain torch), its config, and the checkpoint format.

A checkpoint is `NAME.safetensors` (the weights) beside `NAME.json` (the config and
what the weights were trained on), so a reader can tell what a file is without torch.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import torch
from torch import nn
from torch.nn import functional as F

from surgvil_label.files import atomic_path, write_json
from surgvil_label.segment.data import work_size

CLASSES = ("background", "tool", "needle")
STRIDE = 32  # the encoder's total downsampling; working sizes are padded to a multiple of it
SHIPPED = Path(__file__).with_name("checkpoint") / "segmenter.safetensors"
# MobileNetV2 (Sandler et al. 2018, table 2): expansion t, channels c, repeats n, stride s.
INVERTED_RESIDUALS = ((1, 16, 1, 1), (6, 24, 2, 2), (6, 32, 3, 2), (6, 64, 4, 2), (6, 96, 3, 1), (6, 160, 3, 2),
                      (6, 320, 1, 1))
# ImageNet statistics: the usual input scaling for this encoder, kept so a pretrained encoder could drop in.
MEAN, STD = (0.485, 0.456, 0.406), (0.229, 0.224, 0.225)


@dataclass(frozen=True)
class SegmenterConfig:
    """Network widths and the working resolution (pixels) it runs at.

    A frame is resized to `work_width` wide (aspect kept), padded to a multiple of 32,
    segmented there, and the logits are upsampled back to the frame's size.
    """

    width_mult: float = 0.5
    work_width: int = 320
    decoder_channels: tuple[int, ...] = (64, 32, 24, 16, 8)  # at strides 16, 8, 4, 2, 1
    # Added to the needle's logit before the argmax. Training weighs needle pixels 5x
    # (`TrainConfig.class_weights`), which inflates its odds: the thin wire and thread come
    # out a pixel too wide, and false needle pixels appear on jaw tips.
    needle_offset: float = 0.0
    # Radius (frame pixels) of the guided filter (He et al. 2010) that smooths the upsampled
    # class probabilities along the frame's own edges; 0 upsamples bilinearly alone. At the
    # working size the thread is about a pixel wide and an edge is placed to a working pixel:
    # the filter puts both back on the frame's edges. `guide_eps` is its regularisation, in
    # squared units of the frame's brightness (0 to 1): contrast below its square root is smoothed over.
    guide_radius: int = 0
    guide_eps: float = 0.01
    # How far its tool masks' edges sit outside the tool's, frame pixels (measured, not used
    # to segment): written in each mask folder's note, for the fit to take back.
    tool_edge_px: float = 0.0
    # Whether a frame's logits are averaged with those of its mirror image, mirrored back
    # (test-time augmentation): the thin wire and thread are found more often, at twice the cost.
    flip_average: bool = False

    def __post_init__(self):
        if not 0.25 <= self.width_mult <= 1.5:
            raise ValueError(f"width_mult must be in [0.25, 1.5], got {self.width_mult}")
        if self.work_width < 64 or self.work_width % STRIDE:
            raise ValueError(f"work_width must be a multiple of {STRIDE} and at least 64, got {self.work_width}")
        if len(self.decoder_channels) != 5 or min(self.decoder_channels) < 1:
            raise ValueError(f"decoder_channels needs 5 positive widths (strides 16..1), got {self.decoder_channels}")
        if not -20.0 <= self.needle_offset <= 20.0:
            raise ValueError(f"needle_offset must be a logit offset in [-20, 20], got {self.needle_offset}")
        if not 0 <= self.guide_radius <= 16 or not self.guide_eps > 0:
            raise ValueError(f"guide_radius must be in [0, 16] pixels and guide_eps > 0, got {self.guide_radius}, "
                             f"{self.guide_eps}")
        if not -1.0 <= self.tool_edge_px <= 1.0:
            raise ValueError(f"tool_edge_px must be within [-1, 1] pixels, got {self.tool_edge_px}")
        object.__setattr__(self, "decoder_channels", tuple(int(c) for c in self.decoder_channels))
        object.__setattr__(self, "flip_average", bool(self.flip_average))

    def work_size(self, width: int, height: int) -> tuple[int, int]:
        """(width, height) that a frame of this size is resized to before padding."""
        return work_size(width, height, self.work_width)

    def to_dict(self) -> dict:
        return {**asdict(self), "decoder_channels": list(self.decoder_channels)}

    @classmethod
    def from_dict(cls, d: dict) -> SegmenterConfig:
        return cls(float(d["width_mult"]), int(d["work_width"]), tuple(d["decoder_channels"]),
                   float(d.get("needle_offset", 0.0)), int(d.get("guide_radius", 0)), float(d.get("guide_eps", 0.01)),
                   float(d.get("tool_edge_px", 0.0)), bool(d.get("flip_average", False)))

    def overridden(self, work_width: int | None = None, needle_offset: float | None = None,
                   guide_radius: int | None = None, tool_edge_px: float | None = None,
                   flip_average: bool | None = None) -> SegmenterConfig:
        """This config with the given fields replaced (None keeps a field)."""
        given = {"work_width": work_width, "needle_offset": needle_offset, "guide_radius": guide_radius,
                 "tool_edge_px": tool_edge_px, "flip_average": flip_average}
        return replace(self, **{k: v for k, v in given.items() if v is not None})

    def labels(self, logits: torch.Tensor) -> torch.Tensor:
        """Labels (N, H, W) uint8 from logits or log-probabilities (N, 3, H, W), the needle's offset applied."""
        # The argmax of three, written out: torch's argmax across the channels of an (N, C, H, W)
        # tensor is a strided reduction, ~30x slower on the CPU at a frame's size.
        background, tool, needle = logits.unbind(dim=1)
        labels = torch.where(needle + self.needle_offset > torch.maximum(background, tool), 2, (tool > background).int())
        return labels.to(torch.uint8)


def _divisible(channels: float, by: int = 8) -> int:
    """MobileNet's channel rounding: to a multiple of 8, never more than 10% down."""
    rounded = max(by, int(channels + by / 2) // by * by)
    return rounded + by if rounded < 0.9 * channels else rounded


def _conv_bn(cin: int, cout: int, kernel: int = 3, stride: int = 1, groups: int = 1, act: bool = True) -> nn.Sequential:
    layers = [nn.Conv2d(cin, cout, kernel, stride, kernel // 2, groups=groups, bias=False), nn.BatchNorm2d(cout)]
    return nn.Sequential(*layers, nn.ReLU6(inplace=True)) if act else nn.Sequential(*layers)


class InvertedResidual(nn.Module):
    """Expand (1x1), depthwise 3x3, project (1x1, linear); residual when shapes match."""

    def __init__(self, cin: int, cout: int, stride: int, expand: int):
        super().__init__()
        hidden = cin * expand
        layers = [_conv_bn(cin, hidden, 1)] if expand != 1 else []
        layers += [_conv_bn(hidden, hidden, 3, stride, groups=hidden), _conv_bn(hidden, cout, 1, act=False)]
        self.block = nn.Sequential(*layers)
        self.residual = stride == 1 and cin == cout

    def forward(self, x):
        return x + self.block(x) if self.residual else self.block(x)


class MobileNetV2Encoder(nn.Module):
    """Features at strides 2, 4, 8, 16 and 32 (the U-Net's skips and bottleneck)."""

    def __init__(self, width_mult: float):
        super().__init__()
        cin = _divisible(32 * width_mult)
        stages, self.channels = [[_conv_bn(3, cin, 3, 2)]], []
        for t, c, n, s in INVERTED_RESIDUALS:
            cout = _divisible(c * width_mult)
            for i in range(n):
                stride = s if i == 0 else 1
                if stride == 2:
                    self.channels.append(cin)
                    stages.append([])
                stages[-1].append(InvertedResidual(cin, cout, stride, t))
                cin = cout
        self.channels.append(cin)
        self.stages = nn.ModuleList(nn.Sequential(*s) for s in stages)

    def forward(self, x) -> list[torch.Tensor]:
        features = []
        for stage in self.stages:
            x = stage(x)
            features.append(x)
        return features


class UpBlock(nn.Module):
    """Upsample x2, concatenate the skip, two 3x3 convolutions."""

    def __init__(self, cin: int, skip: int, cout: int):
        super().__init__()
        self.convs = nn.Sequential(_conv_bn(cin + skip, cout), _conv_bn(cout, cout))

    def forward(self, x, skip=None):
        x = F.interpolate(x, scale_factor=2.0, mode="nearest")
        return self.convs(x if skip is None else torch.cat([x, skip], dim=1))


class Segmenter(nn.Module):
    """(B, 3, H, W) uint8-range float RGB -> (B, 3, H, W) class logits; H, W multiples of 32."""

    def __init__(self, config: SegmenterConfig = SegmenterConfig()):
        super().__init__()
        self.config = config
        self.encoder = MobileNetV2Encoder(config.width_mult)
        skips = self.encoder.channels[-2::-1] + [0]  # strides 16, 8, 4, 2, then none at full size
        cin, blocks = self.encoder.channels[-1], []
        for skip, cout in zip(skips, config.decoder_channels):
            blocks.append(UpBlock(cin, skip, cout))
            cin = cout
        self.decoder = nn.ModuleList(blocks)
        self.head = nn.Conv2d(cin, len(CLASSES), 1)
        self.register_buffer("mean", torch.tensor(MEAN).view(1, 3, 1, 1) * 255, persistent=False)
        self.register_buffer("std", torch.tensor(STD).view(1, 3, 1, 1) * 255, persistent=False)
        # What the convolutions compute in; the logits come out float32 either way.
        # `infer.for_inference` lowers it to bfloat16 where the device has the instructions.
        self.compute_dtype = torch.float32

    def forward(self, rgb: torch.Tensor) -> torch.Tensor:
        if rgb.ndim != 4 or rgb.shape[1] != 3 or rgb.shape[2] % STRIDE or rgb.shape[3] % STRIDE:
            raise ValueError(f"expected (B, 3, H, W) with H, W multiples of {STRIDE}, got {tuple(rgb.shape)}")
        lowered = self.compute_dtype != torch.float32
        with torch.autocast(rgb.device.type, dtype=self.compute_dtype, enabled=lowered):
            features = self.encoder((rgb - self.mean) / self.std)
            x, skips = features[-1], features[-2::-1] + [None]
            for block, skip in zip(self.decoder, skips):
                x = block(x, skip)
            return self.head(x).float()


def save_segmenter(model: Segmenter, path: str | Path, provenance: dict) -> None:
    """Writes `path` (.safetensors weights) and its `.json` sidecar, each atomically."""
    from safetensors.torch import save_file

    path = Path(path)
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    with atomic_path(path) as tmp:
        save_file(state, str(tmp))
        tmp.chmod(0o644)  # safetensors creates it owner-only; a shipped file must be readable by all
    write_json(path.with_suffix(".json"), {"config": model.config.to_dict(), "classes": list(CLASSES), **provenance})


def load_segmenter(path: str | Path | None = None, device: str = "cpu") -> Segmenter:
    """The segmenter in eval mode; `path` defaults to the checkpoint shipped with the package."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    path = Path(path) if path is not None else SHIPPED
    meta = checkpoint_info(path)
    model = Segmenter(SegmenterConfig.from_dict(meta["config"]))
    try:
        model.load_state_dict(load_file(str(path)))
    except (SafetensorError, RuntimeError, OSError) as e:
        raise ValueError(f"{path}: not a segmenter checkpoint ({str(e).splitlines()[0]}); "
                         "train one with `surgvil-label train-segmenter`") from None
    return model.to(device).eval()


def checkpoint_info(path: str | Path) -> dict:
    """The JSON sidecar of a checkpoint: config, classes and training provenance."""
    path = Path(path)
    sidecar = path.with_suffix(".json")
    if not path.is_file() or not sidecar.is_file():
        raise ValueError(f"{path}: checkpoint not found (needs {path.name} and {sidecar.name}); "
                         "pass --checkpoint or train one with `surgvil-label train-segmenter`")
    try:
        meta = json.loads(sidecar.read_text())
        SegmenterConfig.from_dict(meta["config"])
    except (ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{sidecar}: not a segmenter config ({e}); re-save the checkpoint") from None
    return meta
