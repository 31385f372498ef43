//! Run assembly (`runner`): the cross-checks made once, errors at their place in each front
//! end's words, and the episode — a run stepped by an external policy — giving the run that the
//! loop gives when the policy computes what the scenario's controller computes.

use smc_servo::error::{Flags, Keywords, Param};
use smc_servo::runner::episode::{Action, with_episode};
use smc_servo::runner::{self, MeasurementKind, Wants};
use smc_servo::scenario::{self, Scenario};
use smc_servo::sensor::FullFrames;
use smc_servo::sim::{self, FrameRecord};

fn sc(name: &str, overrides: &[&str]) -> Scenario {
    let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    scenario::load(name, &o).unwrap()
}

#[test]
fn cross_checks_name_the_parameter_in_each_front_ends_words() {
    let siso = sc("siso-unknown-sign", &[]);
    let e = runner::check(&siso, MeasurementKind::Rendered, &Wants::default()).unwrap_err();
    assert!(e.is_input());
    assert!(e.render(&Flags).starts_with("--measurement rendered:"), "{}", e.render(&Flags));
    assert!(e.render(&Flags).contains("use --measurement ideal"));
    assert!(e.render(&Keywords).starts_with("measurement=\"rendered\":"), "{}", e.render(&Keywords));
    assert!(!e.render(&Keywords).contains("--"));
    let paper = sc("paper", &[]);
    let dump = Wants { frames: FullFrames::Every(1), frames_by: Param::DumpFrames, ..Wants::default() };
    let e = runner::check(&paper, MeasurementKind::Ideal, &dump).unwrap_err();
    assert!(e.render(&Flags).starts_with("--dump-frames:"), "{}", e.render(&Flags));
    let windows = Wants { windows: true, ..Wants::default() };
    let gpu_path = sc("paper", &["tracker.path=\"gpu\""]);
    let e = runner::check(&gpu_path, MeasurementKind::Rendered, &windows).unwrap_err();
    assert!(e.render(&Keywords).starts_with("windows=True:"), "{}", e.render(&Keywords));
    let faults = sc("faults", &[]);
    assert!(runner::check(&faults, MeasurementKind::Ideal, &Wants::default()).is_err());
    assert!(runner::check(&faults, MeasurementKind::Rendered, &Wants::default()).is_ok());
    // Rendered measurement without a GPU is a runtime error, not a panic.
    let r = runner::assemble(&paper, MeasurementKind::Rendered, None, Wants::default());
    assert!(matches!(r, Err(ref e) if !e.is_input()));
}

#[test]
fn scenario_errors_carry_their_key_and_overrides_their_text() {
    let e = scenario::load("paper", &["controller.c=-1".into()]).unwrap_err();
    let at = e.as_input().and_then(|i| i.at.clone());
    assert!(matches!(at, Some(smc_servo::error::At::Key { ref key, .. }) if key == "controller.c"), "{at:?}");
    let e = scenario::load("paper", &["controller..c=1".into()]).unwrap_err();
    assert!(e.render(&Flags).starts_with("--set controller..c=1:"), "{}", e.render(&Flags));
    assert!(!e.render(&Keywords).contains("--"), "{}", e.render(&Keywords));
}

/// The scenario's own controller as the policy: the episode's switches and residuals are the
/// loop's, for a few scenarios and seeds (ideal measurement; the rendered one is the Python
/// tests').
#[test]
fn an_episode_driven_by_the_scenarios_controller_is_the_loops_run() {
    for (name, seed) in [("paper", 1u64), ("paper", 7), ("aligned", 3)] {
        let s = sc(name, &[&format!("seed={seed}"), "duration=12.0"]);
        let reference = {
            let model = s.model().unwrap();
            let mut c = model.controller;
            let mut sensor = sim::IdealSensor::new(model.measurement_sigma, model.seed);
            sim::run(&model.timing, model.plant.as_plant(), &mut c, &mut sensor, &mut |_: &FrameRecord| Ok(()), None)
                .unwrap()
        };
        let mut policy = s.model().unwrap().controller;
        let mut last_y: Option<nalgebra::DVector<f64>> = None;
        let got = with_episode(&s, MeasurementKind::Ideal, None, Wants::default(), |ep| {
            let ep = ep.unwrap();
            loop {
                let o = ep.observation().clone();
                if o.done {
                    return o.so_far;
                }
                let step = match &o.y {
                    Some(y) => {
                        let y = nalgebra::DVector::from_vec(y.clone());
                        let st = policy.step(o.t, &y);
                        last_y = Some(y);
                        st
                    }
                    None => policy.hold(o.t, last_y.as_ref().unwrap()),
                };
                ep.step(Action { u: step.u.as_slice().to_vec(), switch: step.switch }).unwrap();
            }
        });
        assert_eq!(got.switches, reference.switches, "{name} seed {seed}");
        assert_eq!(got.lost_frames, reference.lost_frames);
        assert_eq!(got.residual_rms.to_bits(), reference.residual().rms.to_bits(), "{name} seed {seed}");
        assert_eq!(got.true_rms.to_bits(), reference.true_residual().rms.to_bits());
    }
}

#[test]
fn a_bad_action_is_refused_and_the_sample_waits() {
    let s = sc("paper", &["duration=1.0"]);
    with_episode(&s, MeasurementKind::Ideal, None, Wants::default(), |ep| {
        let ep = ep.unwrap();
        let first = ep.observation().clone();
        for bad in [vec![1.0], vec![f64::NAN, 0.0], vec![0.0, f64::INFINITY]] {
            let e = ep.step(Action { u: bad, switch: None }).unwrap_err();
            assert!(e.is_input() && e.to_string().contains("action"), "{e}");
            assert_eq!(ep.observation().frame, first.frame);
        }
        let next = ep.step(Action { u: vec![0.0, 0.0], switch: None }).unwrap();
        assert_eq!(next.frame, first.frame + 1);
        while !ep.observation().done {
            ep.step(Action { u: vec![0.0, 0.0], switch: None }).unwrap();
        }
        assert!(ep.step(Action { u: vec![0.0, 0.0], switch: None }).is_err(), "stepping past the end");
    });
    // A plant without a camera is not an episode.
    let siso = sc("siso-unknown-sign", &[]);
    assert!(with_episode(&siso, MeasurementKind::Ideal, None, Wants::default(), |ep| ep.is_err()));
}
