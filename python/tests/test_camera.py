"""The perspective camera against OpenCV: the sidecar's `opencv` block (camera_matrix,
dist_coeffs, rvec, tvec) makes `cv2.projectPoints` reproduce our projection (their pixel
centres at integers, ours at i + 0.5), and the rendered disc's red-weight centroid and
`disc_px_true` both equal the area centroid of the disc's rim projected by OpenCV."""

import math

import numpy as np
import pytest

import smc_servo

cv2 = pytest.importorskip("cv2", reason="SKIPPED: opencv-python-headless is not installed")


def rim_centroid(o, centre, radius, n=4096):
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    rim = np.stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a), np.zeros_like(a)], 1)
    p, _ = cv2.projectPoints(rim, np.array(o["rvec"]), np.array(o["tvec"]), np.array(o["camera_matrix"]), np.array(o["dist_coeffs"]))
    p = p.reshape(-1, 2) + 0.5
    x, y = p[:, 0], p[:, 1]
    x2, y2 = np.roll(x, -1), np.roll(y, -1)
    w = x * y2 - x2 * y
    area = w.sum() / 2
    return np.array([((x + x2) * w).sum() / (6 * area), ((y + y2) * w).sum() / (6 * area)])


def test_opencv_projects_the_disc_as_we_render_it(gpu):
    rng = np.random.default_rng(2025)
    checked, worst = 0, [0.0, 0.0, 0.0]
    while checked < 10:
        tilt = rng.uniform(-math.radians(25), math.radians(25), 2)
        k1 = rng.uniform(-0.3, 0.2)
        dist = [k1, rng.uniform(-0.02, 0.02), rng.uniform(-1e-3, 1e-3), rng.uniform(-1e-3, 1e-3), 0.0]
        sc = smc_servo.Scenario.builtin("paper").set("camera.model", "pinhole").set("camera.tilt", list(tilt)).set("camera.distortion", dist)
        theta, psi = (rng.uniform(0.3, 1.1), rng.uniform(1.3, 2.3)), rng.uniform(-math.pi, math.pi)
        with smc_servo.Renderer(sc) as r:
            t = r.truth(theta=theta, psi=psi, noise=0.0)
            img = r.render(theta=theta, psi=psi, noise=0.0).astype(np.int32)
        o, disc = t["opencv"], t["disc"]
        want = rim_centroid(o, disc["centre_world_mm"], disc["radius_mm"])
        if not (30 < want[0] < 610 and 30 < want[1] < 450):
            continue
        red = np.clip(img[..., 0] - np.maximum(img[..., 1], img[..., 2]), 0, None).astype(np.float64)
        ys, xs = np.mgrid[0 : red.shape[0], 0 : red.shape[1]]
        got = np.array([(red * (xs + 0.5)).sum(), (red * (ys + 0.5)).sum()]) / red.sum()
        centre, _ = cv2.projectPoints(np.array([disc["centre_world_mm"]]), np.array(o["rvec"]), np.array(o["tvec"]), np.array(o["camera_matrix"]), np.array(o["dist_coeffs"]))
        errs = [
            np.linalg.norm(got - want),
            np.linalg.norm(np.array(t["disc_px_true"]) - want),
            np.linalg.norm(np.array(t["disc_centre_px"]) - (centre.reshape(2) + 0.5)),
        ]
        worst = [max(a, b) for a, b in zip(worst, errs)]
        assert errs[0] < 0.05 and errs[1] < 0.05, (tilt, dist, theta, psi, errs)
        assert errs[2] < 1e-6, errs
        # Under tilt the centroid is not the centre's image (Heikkilä 2000): a real, small bias.
        checked += 1
    print(f"worst: rendered {worst[0]:.4f} px, disc_px_true {worst[1]:.2e} px, disc_centre_px {worst[2]:.1e} px")


def test_the_affine_camera_has_no_opencv_block(gpu):
    with smc_servo.Renderer("paper") as r:
        t = r.truth()
    assert "opencv" not in t and "disc_centre_px" not in t
