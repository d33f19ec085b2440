"""Training the segmenter: AdamW on cross-entropy + foreground Dice, resumable, atomic output.

Every `save_every` steps the model, optimizer, step and random state go to
`<out stem>.state.pt`; a run given the same `out` continues from there, and the file is
removed once the final checkpoint is in place.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

import surgvil_label
from surgvil_label.files import atomic_path
from surgvil_label.segment import data
from surgvil_label.segment.augment import augment, pad_to_stride
from surgvil_label.segment.model import CLASSES, Segmenter, SegmenterConfig, checkpoint_info, load_segmenter, save_segmenter

Log = Callable[[str], None]


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation and data sizes. `episodes=None`: 1200 synthetic episodes, or none when fine-tuning on user data.

    `threads=None` keeps torch's default; 1 is faster on a CPU that other work shares,
    where two threads keep waiting for each other.
    """

    steps: int = 4800
    batch_size: int = 16
    crop: tuple[int, int] = (160, 256)  # (height, width) of training views, working-resolution pixels
    lr: float | None = None  # None: 2e-3 from scratch, 5e-4 from a checkpoint
    weight_decay: float = 1e-4
    warmup: int = 100
    episodes: int | None = None
    frames_per_episode: int = 4
    val_episodes: int = 48
    seed: int = 0
    log_every: int = 25
    val_every: int = 250
    save_every: int = 100
    workers: int = 2
    threads: int | None = None
    # Unweighted, the needle's softmax sinks towards 0 early and its Dice gradient (which
    # scales with that probability) vanishes: seen as needle IoU 0.000 after 750 steps.
    class_weights: tuple[float, float, float] = (1.0, 1.0, 5.0)

    def __post_init__(self):
        for name in ("steps", "batch_size", "frames_per_episode", "log_every", "val_every", "save_every", "workers"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if len(self.crop) != 2 or min(self.crop) < 32 or any(c % 32 for c in self.crop):
            raise ValueError(f"crop must be (height, width), multiples of 32, got {self.crop}")
        if self.threads is not None and self.threads < 1:
            raise ValueError(f"threads must be >= 1, got {self.threads}")
        if self.episodes is not None and not 0 <= self.episodes <= len(data.TRAIN_SEEDS):
            raise ValueError(f"episodes must be in [0, {len(data.TRAIN_SEEDS)}], got {self.episodes}")


def segmentation_loss(logits: torch.Tensor, labels: torch.Tensor,
                      class_weights: tuple[float, ...] | None = None) -> torch.Tensor:
    """Cross-entropy (optionally class-weighted) plus soft Dice of the foreground classes (tool, needle), over the batch.

    logits (B, 3, H, W), labels (B, H, W) int64. Both terms counter the class imbalance:
    the needle covers well under 1% of a frame.
    """
    weight = None if class_weights is None else torch.tensor(class_weights, dtype=logits.dtype, device=logits.device)
    ce = F.cross_entropy(logits, labels, weight=weight)
    probs = logits.softmax(dim=1)[:, 1:]
    target = F.one_hot(labels, len(CLASSES)).permute(0, 3, 1, 2)[:, 1:].to(probs.dtype)
    intersection = (probs * target).sum(dim=(0, 2, 3))
    total = probs.sum(dim=(0, 2, 3)) + target.sum(dim=(0, 2, 3))
    dice = 1 - (2 * intersection + 1) / (total + 1)
    return ce + dice.mean()


def iou_per_class(predicted: np.ndarray, labels: np.ndarray) -> dict[str, float | None]:
    """IoU of tool and needle over all pixels given; None for a class absent from both."""
    result = {}
    for k, name in enumerate(CLASSES[1:], start=1):
        p, t = predicted == k, labels == k
        union = int((p | t).sum())
        result[name] = int((p & t).sum()) / union if union else None
    return result


def predict_padded(model: Segmenter, images: np.ndarray, batch_size: int = 8) -> np.ndarray:
    """Labels (N, H, W) uint8 for working-size images (N, H, W, 3): padded, segmented, cropped."""
    device = next(model.parameters()).device
    h, w = images.shape[1:3]
    out = []
    with torch.inference_mode():
        for i in range(0, len(images), batch_size):
            batch = np.stack([pad_to_stride(im) for im in images[i:i + batch_size]])
            x = torch.from_numpy(batch).to(device).permute(0, 3, 1, 2).float()
            out.append(model.config.labels(model(x)[:, :, :h, :w]).cpu().numpy())
    return np.concatenate(out)


def evaluate(model: Segmenter, frames: data.FrameSet) -> dict[str, float | None]:
    """Tool and needle IoU of `model` on `frames` at the working resolution."""
    was_training = model.training
    model.eval()
    iou = iou_per_class(predict_padded(model, frames.images), frames.labels)
    model.train(was_training)
    return iou


def state_path(out: str | Path) -> Path:
    """Where a run writing `out` keeps its resumable state."""
    out = Path(out)
    return out.with_name(f"{out.stem}.state.pt")


def train_segmenter(out: str | Path, config: TrainConfig = TrainConfig(), *, model_config: SegmenterConfig | None = None,
                    cache: str | Path = "data/segment-frames", user_data: str | Path | None = None,
                    init: str | Path | None = None, work_width: int | None = None,
                    needle_offset: float | None = None, guide_radius: int | None = None,
                    tool_edge_px: float | None = None, flip_average: bool | None = None, device: str = "cpu",
                    restart: bool = False,
                    log: Log = print) -> dict:
    """Trains (or fine-tunes from `init`) and writes the checkpoint `out` (+ `.json`); returns its provenance.

    `work_width` (the resolution trained and segmented at), `needle_offset`, `guide_radius`,
    `tool_edge_px` and `flip_average` (see `SegmenterConfig`) default to the init checkpoint's, else to `model_config`'s. A
    fine-tuned checkpoint keeps its init's provenance under "init_trained".
    """
    started = time.perf_counter()
    if config.threads:
        torch.set_num_threads(config.threads)
    model = load_segmenter(init, device) if init is not None else Segmenter(model_config or SegmenterConfig()).to(device)
    model.config = model.config.overridden(work_width, needle_offset, guide_radius, tool_edge_px, flip_average)
    work_width = model.config.work_width
    train_set, val_sets, sources = _datasets(config, cache, user_data, work_width, log)
    lr = config.lr or (5e-4 if init is not None else 2e-3)
    optimizer = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=config.weight_decay)
    rng = np.random.default_rng(config.seed)
    step = _resume(state_path(out), model, optimizer, rng, sources, log) if not restart else 0
    model.train()
    running, tick = [], time.perf_counter()
    while step < config.steps:
        for group in optimizer.param_groups:
            group["lr"] = _lr_at(step, config, lr)
        images, labels = _batch(train_set, config, rng, device)
        loss = segmentation_loss(model(images), labels, config.class_weights)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        step += 1
        running.append(loss.item())
        if step % config.log_every == 0 or step == config.steps:
            seconds = (time.perf_counter() - tick) / len(running)
            log(f"step {step}/{config.steps}  loss {np.mean(running):.4f}  lr {_lr_at(step - 1, config, lr):.1e}  "
                f"{seconds:.2f} s/step")
            running, tick = [], time.perf_counter()
        if step % config.val_every == 0 and step < config.steps:
            log(f"step {step}/{config.steps}  val IoU  {_format_iou(model, val_sets)}")
        if step % config.save_every == 0 and step < config.steps:
            _save_state(state_path(out), model, optimizer, rng, step, sources)
    results = {name: evaluate(model, frames) for name, frames in val_sets.items()}
    log(f"step {step}/{config.steps}  final val IoU  {_format_results(results)}")
    provenance = {"trained": {**sources, "train": {**asdict(config), "lr": lr, "device": device}, "init": str(init) if init else None,
                              "validation_iou": results, "seconds": round(time.perf_counter() - started, 1),
                              "torch": torch.__version__, "package": f"surgvil-label {surgvil_label.__version__}"}}
    if init is not None:
        provenance["init_trained"] = {"config": (info := checkpoint_info(init))["config"],
                                      "trained": info.get("trained"), "init_trained": info.get("init_trained")}
    save_segmenter(model.cpu(), out, provenance)
    state_path(out).unlink(missing_ok=True)
    return provenance


def _datasets(config: TrainConfig, cache, user_data, work_width: int, log: Log):
    """Training frames, validation sets by name, and a record of where both came from."""
    episodes = config.episodes if config.episodes is not None else (0 if user_data else 1200)
    progress = _progress_log("synthetic episodes", log)
    train_seeds, val_seeds = data.TRAIN_SEEDS[:episodes], data.VAL_SEEDS[:config.val_episodes]
    sets, val_sets = [], {}
    if episodes:
        sets.append(data.synthetic_frames(cache, train_seeds, config.frames_per_episode, work_width, config.workers, progress))
    if config.val_episodes:
        val_sets["synthetic"] = data.synthetic_frames(cache, val_seeds, 2, work_width, config.workers, progress)
    user = None
    if user_data is not None:
        frames = data.user_frames(user_data, work_width)
        held = (np.arange(len(frames)) % 10 == 0) & (len(frames) > 1)  # every tenth frame validates
        sets.append(data.FrameSet(frames.images[~held], frames.labels[~held]))
        if held.any():
            val_sets["user"] = data.FrameSet(frames.images[held], frames.labels[held])
        user = {"folder": str(user_data), "train_frames": int((~held).sum()), "val_frames": int(held.sum())}
    if not sets:
        raise ValueError("no training frames: pass --user-data DIR or --episodes N > 0")
    sources = {
        "synthetic": {"train_seeds": [train_seeds.start, train_seeds.start + episodes - 1] if episodes else None,
                      "episodes": episodes, "frames_per_episode": config.frames_per_episode,
                      "frames": len(sets[0]) if episodes else 0, "render_scales": list(data.RENDER_SCALES),
                      "val_seeds": [val_seeds.start, val_seeds.start + config.val_episodes - 1] if config.val_episodes else None,
                      "val_frames": len(val_sets["synthetic"]) if config.val_episodes else 0},
        "user_data": user,
    }
    return _Mixture(sets), val_sets, sources


class _Mixture:
    """Draws each sample from one of the frame sets with equal odds (user frames count as much as synthetic)."""

    def __init__(self, sets: list[data.FrameSet]):
        self.sets = sets

    def sample(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        frames = self.sets[int(rng.integers(len(self.sets)))]
        i = int(rng.integers(len(frames)))
        return frames.images[i], frames.labels[i]


def _batch(train_set: _Mixture, config: TrainConfig, rng: np.random.Generator, device: str):
    views = [augment(*train_set.sample(rng), rng, config.crop) for _ in range(config.batch_size)]
    images = torch.from_numpy(np.stack([v[0] for v in views])).to(device).permute(0, 3, 1, 2).float()
    labels = torch.from_numpy(np.stack([v[1] for v in views])).to(device).long()
    return images, labels


def _lr_at(step: int, config: TrainConfig, lr: float) -> float:
    """Linear warm-up, then cosine decay to 5% of `lr`."""
    if step < config.warmup:
        return lr * (step + 1) / config.warmup
    t = min(1.0, (step - config.warmup) / max(1, config.steps - config.warmup))
    return lr * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * t)))


def _save_state(path: Path, model, optimizer, rng, step: int, sources: dict) -> None:
    state = {"model": model.state_dict(), "optimizer": optimizer.state_dict(), "step": step,
             "rng": rng.bit_generator.state, "sources": sources, "model_config": model.config.to_dict()}
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def _resume(path: Path, model, optimizer, rng, sources: dict, log: Log) -> int:
    """The step to continue from: 0 without saved state, else the saved one (state restored)."""
    if not path.exists():
        return 0
    state = torch.load(path, map_location=next(model.parameters()).device, weights_only=False)
    if state["sources"] != sources or state["model_config"] != model.config.to_dict():
        raise ValueError(f"{path}: saved state is from a run with other data or model; pass --restart or delete it")
    model.load_state_dict(state["model"])
    optimizer.load_state_dict(state["optimizer"])
    rng.bit_generator.state = state["rng"]
    log(f"resuming from step {state['step']} ({path})")
    return int(state["step"])


def _format_iou(model, val_sets) -> str:
    return _format_results({name: evaluate(model, frames) for name, frames in val_sets.items()})


def _format_results(results: dict) -> str:
    parts = []
    for name, iou in results.items():
        values = " ".join(f"{k} {'-' if v is None else f'{v:.3f}'}" for k, v in iou.items())
        parts.append(f"{name}: {values}")
    return "  ".join(parts) or "no validation frames"


def _progress_log(label: str, log: Log):
    """Reports cache filling at every tenth of the work."""
    def report(done: int, total: int) -> None:
        if done == total or done % max(total // 10, 1) == 0:
            log(f"{label}: {done}/{total} cached")

    return report
