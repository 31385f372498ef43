"""The paper's arm and camera as a MuJoCo model, closed through smc-servo's public API only.

MuJoCo renders every 640×480 frame (through Mesa's EGL here: ``MUJOCO_GL=egl``), the image
noise is added, :class:`smc_servo.Tracker` finds the red disc in the 100×100 window,
:class:`smc_servo.ExternalLoop` steps the scenario's :class:`smc_servo.Servo` (the paper's
unit vector control with the monitoring function, the 35 ms latency, the lost-target policy)
and the arm follows through :meth:`smc_servo.Arm.cartesian_to_joint` (J⁻¹ with damped least
squares and the joint-speed limit). Nothing here is the project's renderer or arm: the images
are MuJoCo's, the arm is MuJoCo's model integrated by this script.

The camera: MuJoCo's camera looks along its −z axis with its y axis up, so a camera above the
arm of a z-up world sees it mirrored (det K_p < 0), which no pre-compensator of the paper's
set handles. The paper's convention is the world's z axis *away from the camera*: the arm's
joints turn about −z here, and the paper's workspace coordinates are (x, −y) of MuJoCo's
world. The camera's focal lengths (f₀α₁, f₀α₂ px) at the height f₀ + z₀ above the workspace
give the paper's K_p; it is turned by ψ about its optical axis.

    MUJOCO_GL=egl python python/examples/mujoco_rig.py                  # ψ = 0, π/2, π, −2.0, 2.5
    MUJOCO_GL=egl python python/examples/mujoco_rig.py --psi 2.5 --duration 40 --out runs/mj

For each ψ it prints the switch sequence and the true-error RMS (last 10 s) of the MuJoCo rig
beside the project's own rendered run of the same scenario.
"""

from __future__ import annotations

import argparse
import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

import smc_servo  # noqa: E402


def model_xml(sc: smc_servo.Scenario, psi: float) -> str:
    """The rig in MJCF: a grey plate, the two links (grey, neutral: no redness), the red disc of
    the scenario's radius on the wrist, and the camera at ψ."""
    cam, arm = sc.camera, sc.arm
    m = 1e-3  # mm → m
    l1, l2, r = arm.l1 * m, arm.l2 * m, sc.disc_radius * m
    xc = (cam.axis_world[0] * m, -cam.axis_world[1] * m)  # the paper's (x, y) is (x, −y) here
    c, s = math.cos(psi), math.sin(psi)
    fx, fy = cam.focal_px
    # Everything lies below the disc's top face, which is the workspace plane z = 0.
    return f"""
<mujoco model="smc-servo paper rig">
  <visual>
    <headlight ambient="0.75 0.75 0.75" diffuse="0.2 0.2 0.2" specular="0 0 0"/>
    <quality shadowsize="0"/>
    <global offwidth="{cam.width}" offheight="{cam.height}"/>
  </visual>
  <worldbody>
    <geom type="box" pos="0 0 -0.004" size="0.7 0.7 0.001" rgba="0.78 0.78 0.78 1"/>
    <geom type="cylinder" pos="0 0 -0.0025" size="0.03 0.0005" rgba="0.45 0.45 0.45 1"/>
    <body name="link1">
      <joint name="q1" type="hinge" axis="0 0 -1"/>
      <geom type="box" pos="{l1 / 2} 0 -0.002" size="{l1 / 2} 0.018 0.0005" rgba="0.55 0.55 0.55 1"/>
      <body name="link2" pos="{l1} 0 0">
        <joint name="q2" type="hinge" axis="0 0 -1"/>
        <geom type="cylinder" pos="0 0 -0.0012" size="0.024 0.0003" rgba="0.4 0.4 0.4 1"/>
        <geom type="box" pos="{l2 / 2} 0 -0.0006" size="{l2 / 2} 0.013 0.0002" rgba="0.62 0.62 0.62 1"/>
        <site name="disc" pos="{l2} 0 0"/>
        <geom type="cylinder" pos="{l2} 0 -0.0001" size="{r} 0.0001" rgba="0.85 0.08 0.08 1"/>
      </body>
    </body>
    <camera name="cam" pos="{xc[0]} {xc[1]} {cam.distance_mm * m}" xyaxes="{c} {s} 0 {-s} {c} 0"
            focalpixel="{fx} {fy}" resolution="{cam.width} {cam.height}" sensorsize="0.0064 0.0048"/>
  </worldbody>
</mujoco>"""


class MujocoRig:
    """The rig: MuJoCo's frames in, joint rates out. ``measure`` and ``actuate`` are what
    :class:`smc_servo.ExternalLoop` calls."""

    def __init__(self, sc: smc_servo.Scenario, psi: float, sigma: float = 4.0, seed: int = 1):
        self.model = mujoco.MjModel.from_xml_string(model_xml(sc, psi))
        self.data = mujoco.MjData(self.model)
        self.data.qpos[:] = sc.theta0
        mujoco.mj_forward(self.model, self.data)
        cam = sc.camera
        self.renderer = mujoco.Renderer(self.model, cam.height, cam.width)
        self.tracker = smc_servo.Tracker.for_scenario(sc)
        self.arm = sc.arm
        self.psi, self.sigma = psi, sigma
        self.rng = np.random.default_rng(seed)
        self.fx, self.fy = cam.focal_px
        self.cx, self.cy = cam.centre
        self.cam_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, "cam")
        self.site_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "disc")

    def frame(self) -> np.ndarray:
        """The camera's frame with Gaussian noise of σ grey levels."""
        self.renderer.update_scene(self.data, camera="cam")
        img = self.renderer.render()
        if self.sigma > 0:
            noisy = img + self.rng.normal(0.0, self.sigma, img.shape)
            img = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
        return img

    def truth(self) -> tuple:
        """Where the disc's centre projects (its image's centroid: the camera looks straight at
        the workspace plane), px with pixel i's centre at i + ½, from MuJoCo's camera pose."""
        p = self.data.site_xpos[self.site_id] - self.data.cam_xpos[self.cam_id]
        rot = self.data.cam_xmat[self.cam_id].reshape(3, 3)  # columns: the camera's axes
        x, y, z = rot.T @ p
        return (self.cx + self.fx * x / -z, self.cy - self.fy * y / -z)

    def measure(self, t: float, frame: int) -> smc_servo.Reading:
        track = self.tracker.update(self.frame())
        return smc_servo.Reading(
            y=track.centroid,
            status=track.status,
            ambiguous=track.ambiguous,
            true_y=self.truth(),
            theta=tuple(self.data.qpos[:2]),
            psi=self.psi,
        )

    def actuate(self, t0: float, t1: float, u: np.ndarray) -> smc_servo.JointCommand:
        """The arm's joints follow the rates J⁻¹u from t0 to t1 (a velocity-controlled arm; RK4
        at ≤ 1 ms, θ̇ = J(θ)⁻¹ u with the joint-speed limit)."""
        steps = max(1, math.ceil((t1 - t0) / 0.001 - 1e-12))
        h = (t1 - t0) / steps
        th = np.array(self.data.qpos[:2], dtype=float)
        saturated = damped = False
        for _ in range(steps):
            k1 = self.arm.cartesian_to_joint(th, u)
            k2 = self.arm.cartesian_to_joint(th + 0.5 * h * k1.v, u).v
            k3 = self.arm.cartesian_to_joint(th + 0.5 * h * k2, u).v
            k4 = self.arm.cartesian_to_joint(th + h * k3, u).v
            th = th + h / 6.0 * (k1.v + 2 * k2 + 2 * k3 + k4)
            saturated, damped = saturated or k1.saturated, damped or k1.damped
        self.data.qpos[:2] = th
        mujoco.mj_kinematics(self.model, self.data)
        return smc_servo.JointCommand(k1.v, saturated, damped)

    def close(self) -> None:
        self.renderer.close()


def scenario(psi: float, duration: float) -> smc_servo.Scenario:
    """The paper's scenario at a constant ψ."""
    sc = smc_servo.Scenario.builtin("paper").set("camera.psi.events", []).set("camera.psi.initial", psi)
    return sc.set("duration", duration)


def run_rig(psi: float, duration: float, out=None) -> smc_servo.Run:
    sc = scenario(psi, duration)
    rig = MujocoRig(sc, psi)
    try:
        return smc_servo.ExternalLoop(sc, rig.measure, rig.actuate, out=out, force=True).run()
    finally:
        rig.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--psi", type=float, action="append", help="camera angle(s), rad")
    ap.add_argument("--duration", type=float, default=40.0, help="simulated s (default 40)")
    ap.add_argument("--out", help="write each run's folder under this one")
    args = ap.parse_args()
    for psi in args.psi or [0.0, math.pi / 2, math.pi, -2.0, 2.5]:
        out = None if args.out is None else os.path.join(args.out, f"psi{psi:+.3f}")
        mj = run_rig(psi, args.duration, out)
        own = smc_servo.run(scenario(psi, args.duration), measurement="rendered")
        same = "same" if mj.switch_sequence == own.switch_sequence else "DIFFERENT"
        print(
            f"ψ = {psi:+.3f}: MuJoCo switches {mj.switch_sequence} at "
            f"{[round(s['t'], 3) for s in mj.switches]} s, true RMS {mj.true_rms:.3f} px, "
            f"tracking {mj.summary['tracking_error_px']['rms']:.3f} px | project {own.switch_sequence} at "
            f"{[round(s['t'], 3) for s in own.switches]} s, {own.true_rms:.3f} px ({same} sequence)"
        )


if __name__ == "__main__":
    main()
