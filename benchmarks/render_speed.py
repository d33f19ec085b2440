"""Speed of the differentiable renderer (surgvil_label.render) on this machine's CPU.

    python benchmarks/render_speed.py [--repeats 10] [--threads N]

Prints, per instrument, batch size and window size, the median milliseconds of one
forward pass (inputs requiring grad, as in fitting) and of forward + backward of
mask.mean(). The instrument sits 8 cm in front of the camera and the window is a crop
around its wrist, as the fitting renders it. Then the two views one pose-fitting step
renders (surgvil_label/pose/optimize.py): B=8 wrist crops of 64x64, unshaded and shaded
(backward through mask, and image when shaded), and B=8 whole frames downscaled 16x to
60x33 (unshaded); each fresh, and with the winners of an earlier render reused (`winners=`),
as three of every four fitting steps render; as the fit renders them, without depth and
recomputing only the pixels near the silhouette's edge (`FitConfig.band_px`). Last, the
shaded crop and the frame together, as one fitting step renders them (`render_views`).
"""

import argparse
import statistics
import time

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from surgvil_label.instruments import load_instrument
from surgvil_label.pose.config import FitConfig
from surgvil_label.render import View, crop_intrinsics, render, render_views

BATCHES = (1, 8)
SIZES = (64, 96, 128, 256)
FIT_BATCH, CROP_SIZE, FRAME_SIZE = 8, 64, (33, 60)  # FitConfig defaults on a 960x540 video
FIT_SOFTNESS, FIT_BAND = FitConfig().softness, FitConfig().band_px
FULL_K = torch.tensor([[816.0, 0.0, 479.5], [0.0, 816.0, 269.5], [0.0, 0.0, 1.0]])


def configurations(batch: int) -> tuple[torch.Tensor, torch.Tensor]:
    rng = np.random.default_rng(0)
    T = np.tile(np.eye(4), (batch, 1, 1))
    T[:, :3, :3] = Rotation.from_euler("xyz", rng.uniform(-0.6, 0.6, (batch, 3))).as_matrix() @ Rotation.from_euler("x", 2.2).as_matrix()
    T[:, :3, 3] = [0.0, 0.0, 0.08]
    joints = np.tile([0.3, -0.2, 0.6], (batch, 1))
    return torch.tensor(T, dtype=torch.float32), torch.tensor(joints, dtype=torch.float32)


def median_ms(fn, repeats: int) -> float:
    fn()  # warm-up: caches, allocator
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def fitting_cases(box: torch.Tensor):
    """(label, K, height, width, shade) of the views one fitting step renders."""
    crop_K = crop_intrinsics(FULL_K, box, CROP_SIZE, CROP_SIZE)[0]
    h, w = FRAME_SIZE
    frame_K = crop_intrinsics(FULL_K, torch.tensor([-0.5, -0.5, 16 * w - 0.5, 16 * h - 0.5]), h, w)[0]
    return [
        (f"crop {CROP_SIZE}x{CROP_SIZE}", crop_K, CROP_SIZE, CROP_SIZE, False),
        (f"crop {CROP_SIZE}x{CROP_SIZE} shaded", crop_K, CROP_SIZE, CROP_SIZE, True),
        (f"frame {w}x{h}", frame_K, h, w, False),
    ]


def print_fitting_cases(box: torch.Tensor, repeats: int) -> None:
    print(f"\nfitting views, B={FIT_BATCH}: forward + backward ms (mask.mean(), + image.mean() when shaded)")
    print(f"{'instrument':10s} {'view':22s} {'fresh':>8s} {'reused':>8s}")
    T, joints = configurations(FIT_BATCH)
    T.requires_grad_(True)
    joints.requires_grad_(True)
    for name in ("lnd", "mcs"):
        instrument = load_instrument(name)
        for label, K, height, width, shade in fitting_cases(box):
            with torch.no_grad():
                winners = render(instrument, T, joints, K, height, width, softness=FIT_SOFTNESS, shade=False).winners

            def forward_backward(reuse=None):
                out = render(instrument, T, joints, K, height, width, softness=FIT_SOFTNESS, shade=shade, depth=False,
                             winners=reuse, band=FIT_BAND)
                (out.mask.mean() + out.image.mean()).backward() if shade else out.mask.mean().backward()

            fresh, reused = median_ms(forward_backward, repeats), median_ms(lambda: forward_backward(winners), repeats)
            print(f"{name:10s} {label:22s} {fresh:8.1f} {reused:8.1f}")
        print_step_views(instrument, T, joints, box, repeats)


def print_step_views(instrument, T: torch.Tensor, joints: torch.Tensor, box: torch.Tensor, repeats: int) -> None:
    """The shaded crop and the frame as one fitting step renders them: together (`render_views`), the
    geoms posed once for both (`instrument.posed`)."""
    (_, crop_K, size, _, _), _, (_, frame_K, h, w, _) = fitting_cases(box)
    with torch.no_grad():
        winners = [render(instrument, T, joints, K, hh, ww, softness=FIT_SOFTNESS, shade=False).winners
                   for K, hh, ww in ((crop_K, size, size), (frame_K, h, w))]

    def forward_backward(reuse=(None, None)):
        _, geoms = instrument.posed(T, joints)
        crop, frame = render_views(instrument, T, joints, [
            View(crop_K, size, size, shade=True, depth=False, winners=reuse[0]),
            View(frame_K, h, w, shade=False, depth=False, winners=reuse[1]),
        ], softness=FIT_SOFTNESS, band=FIT_BAND, geom_poses=geoms)
        (crop.mask.mean() + crop.image.mean() + frame.mask.mean()).backward()

    fresh, reused = median_ms(forward_backward, repeats), median_ms(lambda: forward_backward(winners), repeats)
    print(f"{instrument.name:10s} {'shaded crop + frame':22s} {fresh:8.1f} {reused:8.1f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--fitting-only", action="store_true", help="only the views of one fitting step")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"render speed, torch {torch.__version__}, {torch.get_num_threads()} threads, float32, median of {args.repeats}")
    # A 4 cm square around the wrist at 8 cm: the crop the fitting renders.
    box = torch.tensor([479.5 - 200.0, 269.5 - 200.0, 479.5 + 200.0, 269.5 + 200.0])
    if args.fitting_only:
        print_fitting_cases(box, args.repeats)
        return
    print(f"{'instrument':10s} {'B':>3s} {'size':>9s} {'forward ms':>11s} {'fwd+bwd ms':>11s} {'fwd+bwd per image':>18s}")
    for name in ("lnd", "mcs"):
        instrument = load_instrument(name)
        for batch in BATCHES:
            T, joints = configurations(batch)
            T.requires_grad_(True)
            joints.requires_grad_(True)
            for size in SIZES:
                K = crop_intrinsics(FULL_K, box, size, size)[0]

                def forward():
                    return render(instrument, T, joints, K, size, size)

                def forward_backward():
                    forward().mask.mean().backward()

                fwd, both = median_ms(forward, args.repeats), median_ms(forward_backward, args.repeats)
                print(f"{name:10s} {batch:3d} {size:4d}x{size:<4d} {fwd:11.1f} {both:11.1f} {both / batch:15.2f} ms")
    print_fitting_cases(box, args.repeats)


if __name__ == "__main__":
    main()
