//! What a run says on the terminal (and through Python).

use std::path::Path;

use crate::report::output::Summary;

/// What `run` prints: the switch sequence and times, the residual, the rendering facts.
pub fn summary_text(s: &Summary, dir: &Path) -> String {
    use std::fmt::Write as _;
    let mut out = String::new();
    let mut seq = vec![s.switches.first().map_or(s.final_q, |w| w.from).to_string()];
    seq.extend(s.switches.iter().map(|w| w.to.to_string()));
    let _ = writeln!(
        out,
        "scenario {} ({} measurement, seed {}): {} frames, {:.1} s simulated in {:.3} s",
        s.scenario, s.measurement, s.seed, s.frames, s.duration_s, s.wall_s
    );
    let _ = writeln!(out, "switch sequence: {}", seq.join("→"));
    for w in &s.switches {
        let _ = writeln!(out, "  t = {:7.3} s  switch {}: S{} → S{}", w.t, w.k, w.from, w.to);
    }
    if let Some(r) = s.max_e_over_phi {
        let holds = if r < 1.0 { "|e| < φ_m at every measured sample" } else { "|e| reached φ_m" };
        let _ = writeln!(out, "monitor: {holds} (largest |e|/φ_m {r:.4})");
    }
    if let Some(m) = s.monitor.filter(|m| !m.settled) {
        let _ = writeln!(out, "warning: {}", unsettled_warning(m.unsettled_cycles));
    }
    let unit = s.unit();
    let _ = writeln!(
        out,
        "residual |e| over the last 10 s: rms {:.4}{unit}, max {:.4}{unit}{}",
        s.residual.rms,
        s.residual.max,
        if s.interrupted { "  (interrupted)" } else { "" }
    );
    if s.true_error.rms.is_finite() {
        let _ = writeln!(
            out,
            "true error |y_true − y_m| over the last 10 s: rms {:.4}{unit}, max {:.4}{unit} ({} controller)",
            s.true_error.rms, s.true_error.max, s.controller
        );
    } else {
        let _ = writeln!(
            out,
            "warning: the target was never measured: no reference started and no true error (null in summary.json; a sweep counts this run a failure)"
        );
    }
    if let (Some(r), Some(t)) = (&s.rendered, &s.tracking_error_px) {
        let _ = writeln!(
            out,
            "rendered on {} ({}), tracker {}: tracking error rms {:.3} px, max {:.3} px, {} lost frames, {:.0} fps",
            r.adapter.name,
            r.adapter.backend,
            r.tracker_path.as_str(),
            t.rms,
            t.max,
            s.lost_frames,
            s.fps
        );
    }
    if s.lost_frames + s.dropped_frames > 0 {
        let _ = writeln!(
            out,
            "target lost {} frames ({} dropped): coasted {}, monitor re-armed {} times, {} frames measured > 1 px off the disc",
            s.lost_frames + s.dropped_frames,
            s.dropped_frames,
            s.coast_frames,
            s.resumes.len(),
            s.identity_errors
        );
    }
    if let Some(j) = &s.joints {
        let _ = writeln!(
            out,
            "joints: {} frames at a joint limit, {} held back by the servo's acceleration or torque limit, {} saturated",
            j.at_limit_frames, j.accel_limited_frames, s.saturated_frames
        );
        if j.blocked {
            let _ = writeln!(
                out,
                "warning: a joint stood at its limit in the last 10 s: the reference asks for motion the joint limits block"
            );
        }
    }
    if let (Some(last), Some(ok)) = (s.estimator_resets.last(), s.estimator_recovered) {
        let verdict = match ok {
            true => "recovered (no reset in the last 10 s)",
            false => "did NOT recover: a reset in the last 10 s, the residual figures are not a tracking controller's",
        };
        let _ = writeln!(
            out,
            "warning: {}'s estimate was reset {} times (last at {:.2} s: {}); {verdict}",
            s.controller,
            s.estimator_resets.len(),
            last.t,
            last.reason
        );
    }
    if s.health.status != crate::sim::HealthStatus::Ok {
        let _ = writeln!(out, "warning: health {}: {}", s.health.status.as_str(), s.health.reasons.join("; "));
    }
    let _ = writeln!(out, "wrote {}", dir.display());
    out
}

/// What a run whose monitor never settled says (the terminal's and Python's warning).
pub fn unsettled_warning(cycles: u32) -> String {
    format!(
        "the monitor went through all its pre-compensators {cycles} times without one that holds: \
         either no S_q makes −K_p S_q Hurwitz — is the image mirrored (det K_p < 0: a camera above \
         a z-up world, a mirror, a sensor read out flipped)? The paper's convention is y = K_p x + \
         y₀ with the world's z axis pointing away from the camera; for either handedness set \
         controller.precompensators = \"image-plane-with-reflections\" and monitor.next = \
         \"best-aligned\" — or the arm cannot follow its commands (blocked at a joint limit, held \
         back by its servo)"
    )
}
