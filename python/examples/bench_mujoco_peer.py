"""The peer the project's rendered loop is measured against: the same closed loop built the way
one would without smc-servo's renderer — MuJoCo's official Python bindings rendering only a
100×100 window of the paper's scene (EGL on Mesa: ``MUJOCO_GL=egl``), the image noise in
numpy, OpenCV's moments of the redness, the scenario's :class:`smc_servo.Servo` and
:class:`smc_servo.Arm` (so the controller costs the same in both), the arm's kinematics in
MuJoCo — against ``smc_servo.run`` of the same scenario, rendered, in the same process and
sitting, each timed three times in turn (the project's rate is the loop's own, as its
``summary.json`` reports it: the frames over the loop's wall time). Each side keeps its GPU
context from loop to loop (the peer its ``mujoco.Renderer``, ``smc_servo.run`` the process's
device), so each one's first loop pays its driver's first draws (the shaders compiled, or
read from Mesa's cache) and the next two do not.

    MUJOCO_GL=egl python python/examples/bench_mujoco_peer.py [SECONDS_SIMULATED]

The window camera is the rig's camera (``mujoco_rig.model_xml``) at 100×100 px of the same
pixel size, its principal point moved each frame so that it sees the window centred on the
tracker's prediction: the pixels are those of the 640×480 frame there. It prints each
loop's frames per second, their ratio, and how far the peer's centroids are from MuJoCo's own
projection of the disc (a check that it tracks what the project tracks).
"""

from __future__ import annotations

import math
import os
import statistics
import sys
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

import smc_servo  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from mujoco_rig import model_xml  # noqa: E402

N = 100  # the window's side, px


class Peer:
    """The 100×100-window loop in MuJoCo (see the module docs)."""

    def __init__(self, sc: smc_servo.Scenario, psi: float, sigma: float = 4.0, seed: int = 1):
        cam = sc.camera
        # A second camera: the rig's, at N×N pixels of the same size (its sensor cut to the
        # window), whose principal point follows the window.
        pix = (0.0064 / cam.width, 0.0048 / cam.height)
        fx, fy = cam.focal_px
        self.sc, self.psi, self.sigma = sc, psi, sigma
        self.model = mujoco.MjModel.from_xml_string(self._with_window(model_xml(sc, psi), cam, fx, fy, pix))
        self.data = mujoco.MjData(self.model)
        self.renderer = mujoco.Renderer(self.model, N, N)
        self.win = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, "win")
        self.cam = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, "cam")
        self.site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "disc")
        self.pix, self.fx, self.fy = pix, fx, fy
        self.cx, self.cy = cam.centre
        self.width, self.height = cam.width, cam.height
        self.seed, self.tau = seed, 40
        self.reset()

    def reset(self) -> None:
        """The arm, the noise and the servo as at the start; the renderer is kept, as one
        keeps it from run to run (as ``smc_servo.run`` keeps the process's device)."""
        self.data.qpos[:] = self.sc.theta0
        mujoco.mj_forward(self.model, self.data)
        self.rng = np.random.default_rng(self.seed)
        self.servo, self.arm = smc_servo.Servo(self.sc), self.sc.arm
        self.period = self.servo.period

    @staticmethod
    def _with_window(xml: str, cam, fx: float, fy: float, pix) -> str:
        # The window camera sits where the rig's camera is, turned as it is.
        i = xml.index('<camera name="cam"')
        j = xml.index("/>", i) + 2
        cam_tag = xml[i:j]
        win_tag = cam_tag.replace('name="cam"', 'name="win"').replace(
            f'resolution="{cam.width} {cam.height}"', f'resolution="{N} {N}"'
        ).replace('sensorsize="0.0064 0.0048"', f'sensorsize="{N * pix[0]} {N * pix[1]}"')
        return xml[:j] + "\n    " + win_tag + xml[j:]

    def window_at(self, c) -> tuple:
        """The window's top-left corner (whole px, inside the frame) centred near c."""
        x = int(min(max(round(c[0] - N / 2), 0), self.width - N))
        y = int(min(max(round(c[1] - N / 2), 0), self.height - N))
        return x, y

    def render_window(self, origin) -> np.ndarray:
        # The principal point (length units, from the sensor's centre) that puts the frame's
        # pixels [origin, origin + N) on this camera's N×N pixels.
        ox, oy = origin
        ppx = (ox + N / 2 - self.cx) * self.pix[0]
        ppy = (oy + N / 2 - self.cy) * self.pix[1]
        self.model.cam_intrinsic[self.win][2:4] = (ppx, ppy)
        self.renderer.update_scene(self.data, camera=self.win)
        return self.renderer.render()

    def centroid(self, img: np.ndarray, origin) -> tuple | None:
        rgb = img.astype(np.int16)
        w = rgb[..., 0] - np.maximum(rgb[..., 1], rgb[..., 2]) - self.tau
        m = cv2.moments(np.maximum(w, 0).astype(np.float32))
        if m["m00"] <= 0:
            return None
        return (origin[0] + m["m10"] / m["m00"] + 0.5, origin[1] + m["m01"] / m["m00"] + 0.5)

    def truth(self) -> tuple:
        p = self.data.site_xpos[self.site] - self.data.cam_xpos[self.cam]
        x, y, z = self.data.cam_xmat[self.cam].reshape(3, 3).T @ p
        return (self.cx + self.fx * x / -z, self.cy - self.fy * y / -z)

    def run(self, frames: int) -> tuple:
        """The loop for ``frames`` frames: (wall s, the largest centroid − projection distance,
        s spent per phase: render, noise, moments, control and kinematics)."""
        c = self.truth()
        worst = 0.0
        phases = dict.fromkeys(("render", "noise", "moments", "control + kinematics"), 0.0)
        clock = time.perf_counter
        started = clock()
        for n in range(frames):
            t0 = clock()
            origin = self.window_at(c)
            img = self.render_window(origin)
            t1 = clock()
            if self.sigma > 0:
                img = np.clip(np.rint(img + self.rng.normal(0.0, self.sigma, img.shape)), 0, 255).astype(np.uint8)
            t2 = clock()
            got = self.centroid(img, origin)
            t3 = clock()
            if got is not None:
                c = got
                tr = self.truth()
                worst = max(worst, math.hypot(c[0] - tr[0], c[1] - tr[1]))
            u = self.servo.step(n * self.period, got).u
            qd = self.arm.cartesian_to_joint(tuple(self.data.qpos[:2]), u).v
            self.data.qpos[:2] = self.data.qpos[:2] + self.period * np.asarray(qd)
            mujoco.mj_kinematics(self.model, self.data)
            t4 = clock()
            for k, dt in zip(phases, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
                phases[k] += dt
        return clock() - started, worst, phases

    def close(self) -> None:
        self.renderer.close()


def main() -> None:
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 20.0
    psi = 0.9
    sc = (
        smc_servo.Scenario.builtin("paper")
        .set("camera.psi.events", [])
        .set("camera.psi.initial", psi)
        .set("duration", seconds)
    )
    frames = int(round(seconds * 30)) + 1
    peer_fps, own_fps, worst, phases = [], [], 0.0, {}
    p = Peer(sc, psi)
    for _ in range(3):
        p.reset()
        wall, w, ph = p.run(frames)
        phases = {k: phases.get(k, 0.0) + v / (3 * frames) for k, v in ph.items()}
        peer_fps.append(frames / wall)
        worst = max(worst, w)
        # The loop's own rate (its frames over its wall time, as summary.json says: without
        # the GPU's opening and the log, summary and figures written after it).
        own_fps.append(smc_servo.run(sc, measurement="rendered").summary["fps"])
    p.close()
    a, b = statistics.median(own_fps), statistics.median(peer_fps)
    print(f"smc_servo.run, rendered:        {', '.join(f'{v:.0f}' for v in own_fps)} fps (median {a:.0f})")
    print(f"MuJoCo 100×100-window peer:     {', '.join(f'{v:.0f}' for v in peer_fps)} fps (median {b:.0f})")
    print(f"ratio (medians): {a / b:.1f}×; the peer's centroids within {worst:.2f} px of MuJoCo's projection")
    print("the peer's frame: " + ", ".join(f"{k} {v * 1e6:.0f} µs" for k, v in phases.items()))


if __name__ == "__main__":
    main()
