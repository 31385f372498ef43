//! Run assembly (`runner`): the cross-checks made once, errors at their place in each front
//! end's words, and the episode — a run stepped by an external policy — giving the run that the
//! loop gives when the policy computes what the scenario's controller computes.

use crate::common;

use smc_servo::app::runner::episode::{Action, with_episode};
use smc_servo::app::runner::{self, MeasurementKind, RunOptions};
use smc_servo::error::{Flags, Keywords, Param};
use smc_servo::run::sensor::FullFrames;
use smc_servo::scenario::{self, Scenario};
use smc_servo::sim::{self, FrameRecord};

fn sc(name: &str, overrides: &[&str]) -> Scenario {
    let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    scenario::load(name, &o).unwrap()
}

#[test]
fn cross_checks_name_the_parameter_in_each_front_ends_words() {
    let siso = sc("siso-unknown-sign", &[]);
    let e = runner::check(&siso, MeasurementKind::Rendered, &RunOptions::default()).unwrap_err();
    assert!(e.is_input());
    assert!(e.render(&Flags).starts_with("--measurement rendered:"), "{}", e.render(&Flags));
    assert!(e.render(&Flags).contains("use --measurement ideal"));
    assert!(e.render(&Keywords).starts_with("measurement=\"rendered\":"), "{}", e.render(&Keywords));
    assert!(!e.render(&Keywords).contains("--"));
    let paper = sc("paper", &[]);
    let dump = RunOptions { frames: FullFrames::Every(1), frames_by: Param::DumpFrames, ..RunOptions::default() };
    let e = runner::check(&paper, MeasurementKind::Ideal, &dump).unwrap_err();
    assert!(e.render(&Flags).starts_with("--dump-frames:"), "{}", e.render(&Flags));
    let windows = RunOptions { windows: true, ..RunOptions::default() };
    let gpu_path = sc("paper", &["tracker.path=\"gpu\""]);
    let e = runner::check(&gpu_path, MeasurementKind::Rendered, &windows).unwrap_err();
    assert!(e.render(&Keywords).starts_with("windows=True:"), "{}", e.render(&Keywords));
    let faults = sc("faults", &[]);
    assert!(runner::check(&faults, MeasurementKind::Ideal, &RunOptions::default()).is_err());
    assert!(runner::check(&faults, MeasurementKind::Rendered, &RunOptions::default()).is_ok());
    // Rendered measurement without a GPU is a runtime error, not a panic.
    let r = runner::assemble(&paper, MeasurementKind::Rendered, None, RunOptions::default());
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

/// The loop's run of `s` measured as `kind`, and the same run stepped as an episode whose policy
/// is the scenario's own controller: (switches, lost frames, residual RMS bits, true RMS bits).
fn loop_and_episode(s: &Scenario, kind: MeasurementKind, gpu: Option<&smc_servo::vision::gpu::Gpu>) -> [Summary; 2] {
    let by_loop = {
        let runner::Assembled { model, mut sensor, .. } =
            runner::assemble(s, kind, gpu, RunOptions::default()).unwrap();
        let mut c = model.controller;
        let r =
            sim::run(&model.timing, model.plant.as_plant(), &mut c, &mut sensor, &mut |_: &FrameRecord| Ok(()), None)
                .unwrap();
        (r.switches.clone(), r.lost_frames, r.residual().rms.to_bits(), r.true_residual().rms.to_bits())
    };
    let mut policy = s.model().unwrap().controller;
    let mut last_y: Option<nalgebra::DVector<f64>> = None;
    let by_episode = with_episode(s, kind, gpu, RunOptions::default(), |ep| {
        let ep = ep.unwrap();
        loop {
            let o = ep.take_observation();
            if o.done {
                let f = o.so_far;
                return (f.switches, f.lost_frames, f.residual_rms.to_bits(), f.true_rms.to_bits());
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
    [by_loop, by_episode]
}

type Summary = (Vec<smc_servo::control::Switch>, u64, u64, u64);

/// The scenario's own controller as the policy: the episode's switches and residuals are the
/// loop's, bit for bit, over camera angles, seeds, controllers and a camera that turns after a
/// switch (the ψ schedule follows the switches the policy reports).
#[test]
fn an_episode_driven_by_the_scenarios_controller_is_the_loops_run() {
    let mut switched = 0;
    for (name, psi, seed, controller) in [
        ("paper", None, 1u64, "smc"),
        ("paper", None, 7, "smc"),
        ("paper-fixed", Some(-2.4), 2, "smc"),
        ("paper-fixed", Some(0.3), 5, "smc-refined"),
        ("paper-fixed", Some(2.0), 3, "broyden"),
        ("aligned", None, 3, "fixed-s"),
    ] {
        let mut o = vec![format!("seed={seed}"), "duration=12.0".into(), format!("controller.kind=\"{controller}\"")];
        o.extend(psi.map(|p: f64| format!("camera.psi.initial={p}")));
        let s = scenario::load(name, &o).unwrap();
        let [by_loop, by_episode] = loop_and_episode(&s, MeasurementKind::Ideal, None);
        switched += !by_loop.0.is_empty() as usize;
        assert_eq!(by_episode, by_loop, "{name} ψ {psi:?} seed {seed} {controller}");
    }
    assert!(switched >= 3, "the cases should exercise switching ({switched} switched)");
}

/// The same with the rendered sensor (the paper's run, its camera turning after the 2nd switch).
/// Needs a GPU adapter (lavapipe in CI); elsewhere, without one, says so and skips.
#[test]
fn a_rendered_episode_is_the_loops_rendered_run() {
    let gpu = common::gpu_or_skip!();
    for seed in [1u64, 4] {
        let s = sc("paper", &[&format!("seed={seed}"), "duration=8.0"]);
        let [by_loop, by_episode] = loop_and_episode(&s, MeasurementKind::Rendered, Some(&gpu));
        assert!(by_loop.0.len() >= 2, "seed {seed}: {:?}", by_loop.0);
        assert_eq!(by_episode, by_loop, "seed {seed}");
    }
}

/// Once an episode is over, its observation is its last sample's — t, frame, y, y_m, the truth,
/// θ, ψ — marked done, with the episode's final figures (whether the last one was read or taken).
#[test]
fn the_final_observation_keeps_the_last_sample() {
    for (take, duration) in [(false, "duration=1.0"), (true, "duration=0.7")] {
        let s = sc("paper", &[duration]);
        with_episode(&s, MeasurementKind::Ideal, None, RunOptions::default(), |ep| {
            let ep = ep.unwrap();
            let mut last = ep.observation().clone();
            let mut k = 0.0;
            while !ep.observation().done {
                last = if take { ep.take_observation() } else { ep.observation().clone() };
                k += 1.0;
                ep.step(Action { u: vec![(k * 0.3_f64).sin() * 40.0, 20.0], switch: None }).unwrap();
            }
            let end = ep.observation();
            assert!(!last.done && last.ym.len() == 2 && last.frame > 10, "{last:?}");
            assert_eq!(
                (end.t, end.frame, &end.y, &end.ym, &end.true_y),
                (last.t, last.frame, &last.y, &last.ym, &last.true_y)
            );
            assert_eq!((end.theta, end.psi, end.status), (last.theta, last.psi, last.status));
            // The figures are the run's, which the last step added to.
            assert!(end.so_far.true_rms.is_finite() && end.so_far.lost_frames == last.so_far.lost_frames);
        });
    }
}

#[test]
fn a_bad_action_is_refused_and_the_sample_waits() {
    let s = sc("paper", &["duration=1.0"]);
    with_episode(&s, MeasurementKind::Ideal, None, RunOptions::default(), |ep| {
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
    assert!(with_episode(&siso, MeasurementKind::Ideal, None, RunOptions::default(), |ep| ep.is_err()));
}

/// Resets of a controller's estimate reach the summary and the terminal, which says whether
/// the run recovered (no reset in its last 10 s) — not only its numbers.
#[test]
fn estimator_resets_are_said_in_the_summary_and_the_terminal() {
    use smc_servo::report::output::{RunLabel, Summary};
    use smc_servo::sim::RunResult;
    let timing = scenario::builtin("paper").unwrap().timing();
    let result = |resets: Vec<(f64, &'static str)>| RunResult {
        frames: 1201,
        estimator_resets: resets,
        ..RunResult::empty(&timing)
    };
    let label = || RunLabel { scenario: "t".into(), seed: 1, measurement: "ideal".into(), controller: "kalman".into() };
    let dir = std::path::Path::new("runs/t");
    for (resets, recovered, says) in [
        (vec![], None, None),
        (vec![(12.0, "non-finite estimate")], Some(true), Some("recovered")),
        (vec![(3.0, "ill-conditioned estimate"), (35.0, "non-finite estimate")], Some(false), Some("did NOT recover")),
    ] {
        let n = resets.len();
        let s = Summary::from_run(label(), &result(resets), 1.0 / 30.0, 1.0);
        assert_eq!(s.estimator_resets.len(), n);
        assert_eq!(s.estimator_recovered, recovered);
        let json = serde_json::to_value(&s).unwrap();
        assert_eq!(json["estimator_resets"].as_array().unwrap().len(), n);
        let text = smc_servo::app::commands::summary_text(&s, dir);
        match says {
            None => assert!(!text.contains("reset"), "{text}"),
            Some(w) => {
                let line = text.lines().find(|l| l.starts_with("warning: kalman's estimate was reset")).unwrap();
                assert!(line.contains(w) && line.contains(&format!("{n} times")), "{line}");
            }
        }
    }
}

/// A batch of episodes ([`smc_servo::app::runner::batch::EpisodeBatch`]), each lane's policy its
/// scenario's controller: every lane's run is the loop's run of its scenario, bit for bit,
/// whatever the other lanes do — lanes of different angles, seeds, controllers and durations
/// (so they end apart), one reset again with another scenario when its first episode ends;
/// `per_atlas`: the lanes drawn into one atlas (the 4 lanes in several atlases when fewer).
fn batch_lanes_are_the_loops_runs(kind: MeasurementKind, gpu: Option<smc_servo::vision::gpu::Gpu>, per_atlas: usize) {
    use smc_servo::app::runner::batch::EpisodeBatch;
    let cases = [
        ("paper", "seed=1", "duration=6.0", "controller.kind=\"smc\""),
        ("paper-fixed", "seed=2", "duration=4.0", "camera.psi.initial=-2.4"),
        ("paper-fixed", "seed=3", "duration=5.0", "controller.kind=\"smc-refined\""),
        ("paper-fixed", "seed=5", "duration=3.0", "controller.kind=\"broyden\""),
    ];
    let later = sc("paper-fixed", &["seed=9", "duration=2.5", "camera.psi.initial=1.1"]);
    let scs: Vec<Scenario> = cases.iter().map(|(n, a, b, c)| sc(n, &[a, b, c])).collect();
    let by_loop = |s: &Scenario| {
        let runner::Assembled { model, mut sensor, .. } =
            runner::assemble(s, kind, gpu.as_ref(), RunOptions::default()).unwrap();
        let mut c = model.controller;
        let r =
            sim::run(&model.timing, model.plant.as_plant(), &mut c, &mut sensor, &mut |_: &FrameRecord| Ok(()), None)
                .unwrap();
        (r.switches.clone(), r.lost_frames, r.residual().rms.to_bits(), r.true_residual().rms.to_bits())
    };
    let expected: Vec<Summary> = scs.iter().map(by_loop).collect();
    let expected_later = by_loop(&later);
    let mut batch = EpisodeBatch::with_lanes_per_atlas(scs.len(), kind, gpu, per_atlas).unwrap();
    batch.reset(scs.iter().cloned().enumerate().collect()).unwrap();
    let mut policies: Vec<_> = scs.iter().map(|s| (s.model().unwrap().controller, None)).collect();
    let mut got: Vec<Option<Summary>> = vec![None; scs.len()];
    let mut got_later = None;
    let mut reset_done = false;
    while got_later.is_none() || got.iter().any(Option::is_none) {
        let mut actions = Vec::new();
        for (k, (policy, last_y)) in policies.iter_mut().enumerate() {
            let o = batch.observation(k).unwrap();
            if o.done {
                actions.push(Action { u: vec![0.0; 2], switch: None });
                continue;
            }
            let step = match &o.y {
                Some(y) => {
                    let y = nalgebra::DVector::from_vec(y.clone());
                    let st = policy.step(o.t, &y);
                    *last_y = Some(y);
                    st
                }
                None => policy.hold(o.t, last_y.as_ref().unwrap()),
            };
            actions.push(Action { u: step.u.as_slice().to_vec(), switch: step.switch });
        }
        batch.step(actions).unwrap();
        for (k, slot) in got.iter_mut().enumerate() {
            let o = batch.observation(k).unwrap();
            if !o.done {
                continue;
            }
            let f = o.so_far.clone();
            let s = (f.switches, f.lost_frames, f.residual_rms.to_bits(), f.true_rms.to_bits());
            if k == 3 && reset_done {
                got_later.get_or_insert(s);
            } else if slot.is_none() {
                *slot = Some(s);
                if k == 3 {
                    // The shortest lane starts again with another scenario; the others go on.
                    batch.reset(vec![(3, later.clone())]).unwrap();
                    policies[3] = (later.model().unwrap().controller, None);
                    reset_done = true;
                }
            }
        }
    }
    for (k, (g, e)) in got.iter().zip(&expected).enumerate() {
        assert_eq!(g.as_ref(), Some(e), "lane {k}: {:?}", cases[k]);
    }
    assert_eq!(got_later.as_ref(), Some(&expected_later), "lane 3 after its reset");
    assert!(expected[0].0.len() >= 2, "the paper's lane switches (its camera turns)");
}

#[test]
fn a_batch_of_ideal_episodes_is_the_loops_runs_lane_by_lane() {
    batch_lanes_are_the_loops_runs(MeasurementKind::Ideal, None, 256);
}

/// Rendered: the lanes' windows in one submission per step. Needs a GPU adapter (lavapipe in
/// CI); elsewhere, without one, says so and skips.
#[test]
fn a_batch_of_rendered_episodes_is_the_loops_runs_lane_by_lane() {
    let gpu = common::gpu_or_skip!();
    batch_lanes_are_the_loops_runs(MeasurementKind::Rendered, Some(gpu), 256);
}

/// More lanes than one atlas holds (3 an atlas: the 4 lanes draw into two, and the lane reset
/// is the second atlas's only one; 2: two full atlases; 1: an atlas a lane): each atlas
/// submitted before the first is read, the same runs bit for bit.
#[test]
fn a_batch_over_several_atlases_is_the_loops_runs_lane_by_lane() {
    for per_atlas in [3, 2, 1] {
        let gpu = common::gpu_or_skip!();
        batch_lanes_are_the_loops_runs(MeasurementKind::Rendered, Some(gpu), per_atlas);
    }
}
