"""The paper's Figures 3–5 from Python: run the paper's experiment (rendered, the CLI's
defaults) and draw the monitoring function against |e| (Fig. 3), the error and the control
(Fig. 4) and the image-plane trajectory against the reference (Fig. 5) with matplotlib.

    python python/examples/figures.py [OUT_DIR]
"""

import pathlib
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import smc_servo  # noqa: E402

out = pathlib.Path(sys.argv[1] if len(sys.argv) > 1 else "figures-py")
out.mkdir(parents=True, exist_ok=True)
run = smc_servo.run(smc_servo.Scenario.builtin("paper"))
log = run.log
print(run)

fig, ax = plt.subplots(figsize=(8, 4))
ax.plot(log["t"], log["phi_m"], label="φ_m (monitoring function)")
ax.plot(log["t"], log["e_norm"], label="|e|")
for s in run.switches:
    ax.axvline(s["t"], color="grey", lw=0.6)
ax.set(xlabel="t [s]", ylabel="[px]", title=f"Fig. 3: switches {run.switch_sequence}", xlim=(0, 10))
ax.legend()
fig.savefig(out / "fig3_monitor.png", dpi=120)

fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
a1.plot(log["t"], log["e1"], label="e₁")
a1.plot(log["t"], log["e2"], label="e₂")
a1.set(ylabel="[px]", title="Fig. 4: error and control")
a1.legend()
a2.plot(log["t"], log["u1"], lw=0.5, label="u₁")
a2.plot(log["t"], log["u2"], lw=0.5, label="u₂")
a2.set(xlabel="t [s]", ylabel="[mm/s]")
a2.legend()
fig.savefig(out / "fig4_error_control.png", dpi=120)

fig, ax = plt.subplots(figsize=(6, 5))
ax.plot(log["ym1"], log["ym2"], "--", label="y_m (reference)")
ax.plot(log["y1"], log["y2"], lw=0.8, label="y (measured centroid)")
ax.set(xlabel="y₁ [px]", ylabel="y₂ [px]", title="Fig. 5: image-plane trajectory")
ax.invert_yaxis()
ax.legend()
fig.savefig(out / "fig5_trajectory.png", dpi=120)
print(f"wrote {out}/fig3_monitor.png, fig4_error_control.png, fig5_trajectory.png")
