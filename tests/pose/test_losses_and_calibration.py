import numpy as np
import torch

from surgvil_label.pose.accuracy import pose_errors
from surgvil_label.pose.calibration import DepthCalibration, fit_depth_calibration
from surgvil_label.pose.losses import dice_loss, ssim_loss, temporal_loss


def test_dice_loss_is_zero_for_a_match_and_one_for_disjoint_masks():
    a = torch.zeros(2, 8, 8)
    a[:, 2:6, 2:6] = 1
    b = torch.zeros(2, 8, 8)
    b[:, 6:, 6:] = 1
    assert torch.allclose(dice_loss(a, a, eps=0.0), torch.zeros(2))
    assert torch.allclose(dice_loss(a, b, eps=0.0), torch.ones(2))


def test_ssim_loss_zero_for_identical_images_and_forgives_optical_blur():
    import kornia

    image = torch.rand(1, 3, 16, 16)
    assert ssim_loss(image, image, blur_px=0).item() < 1e-4
    assert ssim_loss(image, torch.rand(1, 3, 16, 16), blur_px=0).item() > 0.5
    seen = kornia.filters.gaussian_blur2d(image, (5, 5), (1.0, 1.0))  # the camera's softer view of it
    assert ssim_loss(image, seen, blur_px=1.0).item() < 0.5 * ssim_loss(image, seen, blur_px=0).item()


def test_ssim_loss_equals_kornias_ssim_of_the_blurred_composite_with_its_gradient():
    import kornia

    torch.manual_seed(0)
    for shape in [(2, 3, 64, 64), (1, 3, 9, 20)]:
        composite = torch.rand(*shape, dtype=torch.float64, requires_grad=True)
        observed = torch.rand(*shape, dtype=torch.float64)
        for blur in (0.0, 1.0):
            blurred = composite if blur == 0 else kornia.filters.gaussian_blur2d(composite, (5, 5), (blur, blur))
            expected = 1 - kornia.metrics.ssim(blurred, observed, 7).flatten(1).mean(1)
            ours = ssim_loss(composite, observed, blur_px=blur)
            torch.testing.assert_close(ours, expected, atol=1e-12, rtol=1e-12)
            (g_ours,) = torch.autograd.grad(ours.sum(), composite)
            (g_expected,) = torch.autograd.grad(expected.sum(), composite)
            torch.testing.assert_close(g_ours, g_expected, atol=1e-12, rtol=1e-9)


def test_se3_exp_equals_kornias_with_its_gradient():
    from kornia.geometry.liegroup import Se3

    from surgvil_label.pose.optimize import se3_exp

    xi = torch.cat([torch.zeros(1, 6), torch.randn(7, 6, generator=torch.Generator().manual_seed(0))]).double()
    xi[1:, 3:] *= 1.5  # rotations up to a few radians
    xi.requires_grad_(True)
    ours, theirs = se3_exp(xi), Se3.exp(xi).matrix()
    assert torch.allclose(ours, theirs, atol=1e-12)
    weights = torch.randn(8, 4, 4, dtype=torch.float64)
    (grad_ours,) = torch.autograd.grad((ours * weights).sum(), xi)
    (grad_theirs,) = torch.autograd.grad((theirs * weights).sum(), xi)
    assert torch.allclose(grad_ours, grad_theirs, atol=1e-10)


def test_temporal_loss_penalises_acceleration_not_velocity():
    steady = torch.eye(4).repeat(5, 1, 1)
    steady[:, 0, 3] = torch.arange(5) * 0.002
    jerky = steady.clone()
    jerky[2, 0, 3] += 0.003
    assert temporal_loss(steady).max() < 1e-5
    assert temporal_loss(jerky).max() > 2e-3


def test_depth_calibration_recovers_an_affine_map_and_keeps_the_projection():
    z_est = np.linspace(0.06, 0.14, 20)
    calibration, report = fit_depth_calibration(z_est, 1.05 * z_est - 0.002)
    assert abs(calibration.a - 1.05) < 1e-9 and abs(calibration.b + 0.002) < 1e-9
    assert report["rmse_after_m"] < 1e-9 < report["rmse_before_m"]
    narrow = np.linspace(0.10, 0.105, 10)  # too narrow for a slope: offset only
    offset, _ = fit_depth_calibration(narrow, narrow + 0.001)
    assert offset.a == 1.0 and abs(offset.b - 0.001) < 1e-12
    tool = np.eye(4)
    tool[:3, 3] = [0.01, -0.02, 0.1]
    shaft, moved = DepthCalibration(1.1, 0.0).apply(tool.copy(), tool)
    assert abs(moved[2, 3] - 0.11) < 1e-12
    np.testing.assert_allclose(moved[:2, 3] / moved[2, 3], tool[:2, 3] / tool[2, 3])
    np.testing.assert_allclose(shaft[:3, 3], moved[:3, 3])


def test_pose_errors_count_the_needle_driver_symmetry():
    def doc(instrument, R):
        T = np.eye(4)
        T[:3, :3] = R
        frame = {"T_camera_tool": T.tolist(), "tip_camera": [0, 0, 0.1], "joints": {"jaw": 0.2}}
        return {"instrument": instrument, "frames": [frame] * 3}

    half_turn = np.diag([-1.0, -1.0, 1.0])
    assert pose_errors(doc("lnd", half_turn), doc("lnd", np.eye(3)))["rotation_deg"].max() < 1e-6
    assert pose_errors(doc("mcs", half_turn), doc("mcs", np.eye(3)))["rotation_deg"].min() > 179


def test_pixels_of_another_instrument_count_neither_for_nor_against_a_pose(synth_episode):
    """A band of the tool hidden by another instrument: marked hidden, the true pose scores as if unhidden."""
    import json

    import cv2

    from surgvil_label.instruments import load_instrument
    from surgvil_label.pose.config import FitConfig
    from surgvil_label.pose.optimize import loss_terms
    from surgvil_label.pose.targets import FrameViews, build_targets, frame_intrinsics
    from surgvil_label.video import Camera, read_frames

    clip = synth_episode(frames=1, seed=3)
    camera, config = Camera.load(clip / "camera.json"), FitConfig()
    rgb = next(read_frames(clip / "video.mp4"))
    tool = cv2.imread(str(clip / "masks" / "000000.png"), cv2.IMREAD_GRAYSCALE) == 1
    truth = json.loads((clip / "gt.json").read_text())["frames"][0]
    T = torch.tensor([truth["T_camera_shaft"]], dtype=torch.float32)
    q = torch.tensor([[truth["joints"][n] for n in ("pitch", "yaw", "jaw")]], dtype=torch.float32)
    band = np.zeros_like(tool)
    ys, xs = np.nonzero(tool)
    band[:, int(np.percentile(xs, 40)):int(np.percentile(xs, 60))] = True
    instrument = load_instrument("lnd")

    def dice(observed, hidden):
        view = FrameViews(0, rgb, observed, config.frame_downscale, hidden)
        tool_pose = instrument.tool_pose(T, q).numpy()
        targets = build_targets([view], tool_pose, camera, frame_intrinsics(camera, config.frame_downscale),
                                config.crop_size, "cpu")
        return loss_terms(instrument, T, q, targets, config, None)["dice"].item()

    whole, ignored, against = dice(tool, None), dice(tool & ~band, band), dice(tool & ~band, None)
    assert abs(ignored - whole) < 0.01  # ignored: the true pose scores as if nothing hid it
    assert against - whole > 0.04  # as background the hidden band would count against it
