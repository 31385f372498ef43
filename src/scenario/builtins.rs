//! The built-in scenarios (`paper`, `faults`, …).

use super::*;

/// The built-in `paper` scenario: the paper's experiment (ψ = π against a nominal π/2,
/// the camera turned to π/2 after the second switch; the README's Quick start).
pub(super) fn paper() -> Scenario {
    Scenario {
        name: "paper".into(),
        description: "The paper's experiment: ψ = π against a nominal π/2, ψ steps to π/2 after the 2nd switch; expect S0→S1→S2→S3→S0".into(),
        duration: 40.0,
        seed: 1,
        timing: TimingSpec::default(),
        arm: ArmSpec::default(),
        camera: CameraSpec {
            psi: PsiSpec { initial: PI, events: vec![PsiEvent::AfterSwitch { switch: 2, delay: 0.1, to: FRAC_PI_2 }] },
            ..CameraSpec::default()
        },
        reference: ReferenceSpec::default(),
        controller: ControllerSpec::default(),
        monitor: MonitorSpec::default(),
        noise: NoiseSpec::default(),
        tracker: TrackerSpec::default(),
        loss: LossSpec::default(),
        plant: PlantSpec::default(),
        faults: Vec::new(),
    }
}

/// The built-in `faults` scenario: the paper's experiment with a mix of faults after the
/// monitor has settled (the last switch is at about 3.9 s): a full occlusion for 0.5 s, a
/// half occlusion for 1 s, 20 % of the frames dropped for 4 s, a red distractor crossing
/// below the disc through the tracking window, and the light dimmed to 60 % for 2 s.
fn faults() -> Scenario {
    Scenario {
        name: "faults".into(),
        description: "The paper's run with faults: occlusions, dropped frames, a red distractor, dim light".into(),
        faults: vec![
            Fault::Occlusion { t0: 12.0, t1: 12.5, fraction: 1.0, rect: None },
            Fault::Occlusion { t0: 16.0, t1: 17.0, fraction: 0.5, rect: None },
            Fault::Drop { t0: 20.0, t1: Some(24.0), probability: 0.2 },
            Fault::Distractor {
                t0: 26.0,
                t1: 30.0,
                image_px: [250.0, 300.0],
                radius: 10.0,
                velocity: [60.0, 0.0],
                colour: [220, 30, 30],
            },
            Fault::Illumination { t0: 33.0, t1: 35.0, gain: 0.6, offset: 0.0, ramp: 0.5 },
        ],
        ..paper()
    }
}

/// The built-in `nonlinear-mimo` scenario: the plant of [`crate::plant::nonlinear_mimo`],
/// K_p rotated by −2.2 rad, so S₀ and S₁ are wrong and S₂ (36° off) is right; sampled at 1 kHz.
/// c_d = 4: (10) asks c_d to cover the Hurwitz margin of the S_q in use, and with K_p's 2:1
/// scaling and S_q up to 45°–70° off, 1.5 lets a poorly aligned S_q hold a residual that the
/// monitor catches only late (tried on the grid test: switches up to 27 s into a 30 s run).
/// offset 0.15: above the discrete-time chattering band |K_p| ρ T (≈ 0.02–0.09 here), as the
/// paper's 15 px sits above its image noise; with 0.05 the monitor switched on chattering.
fn nonlinear_mimo() -> Scenario {
    Scenario {
        name: "nonlinear-mimo".into(),
        description: "The paper's general case: l = 2, unmeasured ISS η-subsystem, polynomial φ₁, unknown rotated K_p"
            .into(),
        duration: 30.0,
        seed: 1,
        timing: TimingSpec { fps: 1000.0, latency: 0.0, inner_step: 0.0005 },
        reference: ReferenceSpec::Circle(CircleRef { gamma: [1.0, 1.0], radius: 1.0, omega: 1.0, phase: 0.0 }),
        controller: ControllerSpec::Smc(SmcSpec { c: 3.0, c_d: 4.0, delta: 0.5, ..SmcSpec::default() }),
        monitor: MonitorSpec { lambda_m: 0.5, lambda_c: 0.4, offset: 0.15, a0: 1.0, a1: 1.0, ..Default::default() },
        noise: NoiseSpec { measurement_px: 0.0, image_sigma: 0.0, ..Default::default() },
        plant: PlantSpec::NonlinearMimo(NonlinearMimoSpec::default()),
        ..paper()
    }
}

/// The built-in `siso-unknown-sign` scenario: [`crate::plant::siso`] with k_p = +2 against a
/// first guess S₀ = −1 (one switch expected).
fn siso_unknown_sign() -> Scenario {
    Scenario {
        name: "siso-unknown-sign".into(),
        description: "The paper's SISO remark: l = 1, relative degree one, sign of k_p unknown, Q = {S = −1, S = +1}"
            .into(),
        duration: 20.0,
        seed: 1,
        timing: TimingSpec { fps: 1000.0, latency: 0.0, inner_step: 0.0005 },
        reference: ReferenceSpec::Sine(SineRef { gamma: vec![1.0], amplitude: 1.0, omega: 1.0 }),
        controller: ControllerSpec::Smc(SmcSpec {
            c: 1.0,
            c_d: 1.5,
            delta: 0.5,
            precompensators: PreCompSpec::Named(PreCompSet::Sign),
            ..SmcSpec::default()
        }),
        monitor: MonitorSpec { lambda_m: 0.5, lambda_c: 0.4, offset: 0.05, a0: 1.0, a1: 1.0, ..Default::default() },
        noise: NoiseSpec { measurement_px: 0.0, image_sigma: 0.0, ..Default::default() },
        plant: PlantSpec::SisoUnknownSign(SisoSpec::default()),
        ..paper()
    }
}

/// A built-in scenario: its name and constructor (the description is in the scenario itself).
type Builtin = (&'static str, fn() -> Scenario);

const BUILTINS: &[Builtin] = &[
    ("paper", paper),
    ("paper-fixed", || Scenario {
        name: "paper-fixed".into(),
        description: "The paper's setup with ψ = π throughout; expect S0→S1→S2→S3, then tracking".into(),
        camera: CameraSpec { psi: PsiSpec { initial: PI, events: vec![] }, ..CameraSpec::default() },
        ..paper()
    }),
    ("aligned", || Scenario {
        name: "aligned".into(),
        description: "Nominal camera ψ = π/2, so S0 is right from the start: expect no switch".into(),
        camera: CameraSpec { psi: PsiSpec { initial: FRAC_PI_2, events: vec![] }, ..CameraSpec::default() },
        ..paper()
    }),
    ("faults", faults),
    ("nonlinear-mimo", nonlinear_mimo),
    ("siso-unknown-sign", siso_unknown_sign),
];

/// Names and one-line descriptions of the built-in scenarios.
pub fn builtins() -> Vec<(String, String)> {
    BUILTINS.iter().map(|(n, f)| (n.to_string(), f().description)).collect()
}

/// The built-in scenario `name`.
pub fn builtin(name: &str) -> Result<Scenario, Error> {
    BUILTINS.iter().find(|(n, _)| *n == name).map(|(_, f)| f()).ok_or_else(|| {
        let names: Vec<&str> = BUILTINS.iter().map(|(n, _)| *n).collect();
        Error::input(format!("unknown scenario '{name}' (built-ins: {})", names.join(", ")))
    })
}
