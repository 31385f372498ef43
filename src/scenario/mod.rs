//! Scenarios: everything a run needs (arm, camera and its ψ schedule, reference, controller,
//! monitor, timing, noise, duration, seed, plant) as a TOML document, validated on load, the
//! built-in scenarios, and the one conversion into the core's plain types ([`Scenario::model`]).
//!
//! Every section and key is optional in a file: what is left out takes the value of the `paper`
//! scenario's defaults. Sections with a `kind` (`plant`, `reference`, `controller`) are typed:
//! each kind has exactly its own keys, so a key that kind does not use is an unknown key, and
//! unknown keys are errors. Loading never panics: every failure is an [`Error::Input`] naming
//! the key (or file) and what is wrong.

mod builtins;
pub mod faults;
mod load;
mod model;
mod overrides;
mod schema;
mod sections;
mod validate;

use builtins::paper;
use load::{first_line, from_table};
use overrides::apply_override;

pub use builtins::{builtin, builtins};
pub use load::{ScenarioTree, from_toml, load};
pub use model::*;
pub use schema::*;
pub use sections::{CONTROLLER_KINDS, PLANT_KINDS, REFERENCE_KINDS};

use std::f64::consts::{FRAC_PI_2, PI};
use std::path::Path;
use std::sync::Arc;

use nalgebra::{DMatrix, DVector, Vector2};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::Error;
use crate::camera::{Camera, Lens, PsiEvent, PsiSchedule};
use crate::control::{
    Adaptive, Calibrated, Controller, EstimatedJacobian, EstimatorLimits, JacobianEstimator, Modulation,
    MonitoringFunction, PreCompensators, ReferenceModel, ReferenceSignal, Refinement, SmcMonitor, SmcRefined,
    UnitVectorControl,
};
use crate::kinematics::Arm;
use crate::plant::{Flags, NormalForm, Observation, Plant, VisualServo};
use crate::scenario::faults::Fault;
use crate::sim::{FrameJitter, LatencyJitter, LossPolicy, Timing};
use crate::vision::tracker::TrackerConfig;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtins_validate_and_round_trip_through_toml() {
        for (name, _) in builtins() {
            let sc = builtin(&name).unwrap();
            sc.validate().unwrap();
            let back = from_toml("x", &sc.to_toml()).unwrap();
            assert_eq!(back, sc, "{name}");
        }
    }

    /// An episode's typed settings give the scenario the TOML overrides of the same keys give
    /// (any built-in with a circle reference, any values), and bad values are refused by name.
    #[test]
    fn episode_settings_are_the_overrides_of_their_keys() {
        let mut rng = crate::rng::Rng::new(7, 0);
        for name in ["paper", "paper-fixed", "faults", "aligned"] {
            let base = builtin(name).unwrap();
            for _ in 0..6 {
                let u = |rng: &mut crate::rng::Rng, a: f64, b: f64| a + (b - a) * rng.uniform();
                let (seed, psi) = ((u(&mut rng, 0.0, 1e9)) as u64, u(&mut rng, -3.1, 3.1));
                let (radius, phase) = (u(&mut rng, 20.0, 90.0), u(&mut rng, -3.0, 3.0));
                let theta0 = [u(&mut rng, 0.2, 1.2), u(&mut rng, 0.3, 1.5)];
                let run = RunSettings { seed: Some(seed), duration: Some(7.5), tracker: Some(TrackerPathChoice::Cpu) };
                let s = EpisodeSettings {
                    run,
                    psi: Some(psi),
                    radius: Some(radius),
                    phase: Some(phase),
                    theta0: Some(theta0),
                };
                let typed = base.with_episode(&s).unwrap();
                let overrides = [
                    format!("seed={seed}"),
                    "duration=7.5".into(),
                    "tracker.path=\"cpu\"".into(),
                    format!("camera.psi.initial={psi:?}"),
                    "camera.psi.events=[]".into(),
                    format!("reference.radius={radius:?}"),
                    format!("reference.phase={phase:?}"),
                    format!("arm.theta0=[{:?}, {:?}]", theta0[0], theta0[1]),
                ];
                assert_eq!(typed, base.with_overrides(&overrides).unwrap(), "{name}");
            }
            assert_eq!(base.with_episode(&EpisodeSettings::default()).unwrap(), base, "{name}: nothing set");
        }
        let paper = builtin("paper").unwrap();
        let bad = [
            (EpisodeSettings { psi: Some(f64::NAN), ..Default::default() }, "psi"),
            (EpisodeSettings { radius: Some(-1.0), ..Default::default() }, "radius"),
            (EpisodeSettings { phase: Some(f64::INFINITY), ..Default::default() }, "phase"),
            (EpisodeSettings { theta0: Some([0.3, f64::NAN]), ..Default::default() }, "theta0"),
            (
                EpisodeSettings {
                    run: RunSettings { duration: Some(0.0), ..Default::default() },
                    ..Default::default()
                },
                "duration",
            ),
        ];
        for (s, key) in bad {
            let e = paper.with_episode(&s).unwrap_err().to_string();
            assert!(e.contains(key) && !e.contains('\n'), "{key}: {e}");
        }
        let siso = builtin("siso-unknown-sign").unwrap();
        let e = siso.with_episode(&EpisodeSettings { radius: Some(30.0), ..Default::default() }).unwrap_err();
        assert!(e.to_string().contains("not a circle"), "{e}");
    }

    #[test]
    fn errors_name_the_key() {
        let cases = [
            ("duration = -1", "duration"),
            ("[timing]\nfps = 0", "timing.fps"),
            ("[controller]\nc = nan", "controller.c"),
            ("[monitor]\nlambda_m = inf", "monitor.lambda_m"),
            ("[monitor]\nnext = \"sideways\"", "monitor.next"),
            ("[arm]\nl1 = \"long\"", "arm.l1"),
            ("[arm]\nbogus = 1", "bogus"),
            ("[controller]\nprecompensators = []", "precompensators"),
            ("[controller]\nprecompensators = [[[1.0, 0.0]]]", "precompensators"),
            ("[controller]\nprecompensators = \"diagonal\"", "controller.precompensators"),
            ("[controller]\nkind = \"pid\"", "controller.kind"),
            ("[controller]\nkind = \"calibrated\"\nc = 2", "controller.c"),
            ("[controller]\nkind = \"calibrated\"\ngain = -1", "controller.gain"),
            ("[controller]\nkind = \"calibrated\"\nkp_nominal = [[1.0, 2.0], [2.0, 4.0]]", "controller.kp_nominal"),
            (
                "[plant]\nkind = \"siso-unknown-sign\"\n[reference]\nkind = \"hold\"\ngamma = [1.0]\n[controller]\nkind = \"calibrated\"",
                "controller.kp_nominal",
            ),
            ("[controller]\nc = \"x\"", "controller.c"),
            (
                "[[camera.psi.events]]\nkind = \"step\"\nt = 5\nto = 1\n[[camera.psi.events]]\nkind = \"step\"\nt = 2\nto = 0",
                "events[1]",
            ),
            ("[reference]\ngamma = [1.0, 0.0]", "reference.gamma[1]"),
            ("[reference]\nkind = \"sine\"\nradius = 3", "reference.radius"),
            ("[reference]\nkind = \"spiral\"", "reference.kind"),
            ("[plant]\nkp = nan", "plant.kp"),
            ("[plant]\nkind = \"nonlinear-mimo\"\neta0 = [1.0]", "plant.eta0"),
            ("[plant]\nkind = \"nonlinear-mimo\"\nkp_rotation = nan", "plant.kp_rotation"),
            ("duration = = 3", "line 1"),
            ("[controller]\nkind = \"smc-refined\"\nfallback = 1.0", "controller.fallback"),
            ("[controller]\nkind = \"smc-refined\"\nmemory = -1", "controller.memory"),
            ("[controller]\nkind = \"smc-refined\"\nmemory = nan", "controller.memory"),
            ("[controller]\nkind = \"smc-refined\"\ngain = inf", "controller.gain"),
            ("[controller]\nkind = \"smc-refined\"\nmax_cond = 0.5", "controller.max_cond"),
            ("[controller]\nkind = \"smc-refined\"\nsettle = 0", "controller.settle"),
            ("[controller]\nkind = \"smc-refined\"\nprobe_speed = 1", "probe_speed"),
            ("[controller]\nkind = \"smc-refined\"\ninitial_q = 9", "controller.initial_q"),
        ];
        for (text, want) in cases {
            let e = from_toml("f.toml", text).unwrap_err().to_string();
            assert!(e.contains(want), "{text:?} → {e}");
            assert!(!e.contains('\n'), "one line: {e}");
        }
    }

    #[test]
    fn overrides_apply_and_are_validated() {
        let sc = load("paper", &["controller.c=3".into(), "camera.psi.initial=0.5".into()]).unwrap();
        let ControllerSpec::Smc(k) = &sc.controller else { panic!("smc") };
        assert_eq!(k.c, 3.0);
        assert_eq!(sc.camera.psi.initial, 0.5);
        assert!(load("paper", &["controller.c=-3".into()]).is_err());
        assert!(load("paper", &["nokey".into()]).is_err());
        assert!(load("nope", &[]).is_err());
        // A new kind starts its section afresh, with that kind's defaults.
        let sc = load("paper", &["reference.kind=\"hold\"".into()]).unwrap();
        assert_eq!(sc.reference, ReferenceSpec::Hold(HoldRef::default()));
        let e = load("paper", &["plant.kp=nan".into()]).unwrap_err().to_string();
        assert!(e.contains("plant.kp") && e.contains("unknown field"), "{e}");
    }

    #[test]
    fn the_model_is_the_scenario() {
        let sc = builtin("nonlinear-mimo").unwrap();
        let m = sc.model().unwrap();
        assert_eq!(m.plant.as_plant().dim(), 2);
        assert_eq!(m.plant.as_plant().initial_state().as_slice(), &[2.0, -1.0, 0.5, -0.3]);
        assert_eq!(m.timing.frames(), 30_001);
        let sc = builtin("paper").unwrap();
        let PlantModel::VisualServo(vs) = sc.model().unwrap().plant else { panic!("visual servo") };
        let y = vs.camera.projection(sc.camera.psi.initial).project(vs.arm.forward(vs.theta0));
        assert!((y - Vector2::new(330.0, 275.0)).norm() < 1e-9);
    }
}
