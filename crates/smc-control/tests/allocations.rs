//! `Servo::step` with the paper's controller allocates nothing once warmed up: measured
//! samples, switches, a long loss (hold, coasting, the resume after it) and one-sample losses.
//! Counted with a global allocator that counts.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use nalgebra::{DVector, Matrix2, Vector2};
use smc_control::control::*;
use smc_control::servo::{LossPolicy, Servo, ServoStatus};

struct Counting;

static ALLOCS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static A: Counting = Counting;

#[test]
fn servo_step_allocates_nothing_once_warmed_up() {
    let reference = ReferenceModel::new(
        DVector::from_element(2, 1.0),
        ReferenceSignal::Circle { radius: 40.0, omega: std::f64::consts::PI / 5.0, phase: 0.0 },
    );
    let smc = SmcMonitor::new(
        reference,
        Modulation::default(),
        UnitVectorControl::default(),
        PreCompensators::image_plane(),
        MonitoringFunction::paper(),
        0,
    );
    let period = 1.0 / 30.0;
    let mut servo = Servo::new(smc, LossPolicy::default(), period);
    // ẏ = K_p u, K_p the paper's at ψ = π (S0 fails: the monitor switches), one sample late.
    let (s, c) = std::f64::consts::PI.sin_cos();
    let kp = Matrix2::new(0.71 * c, -0.71 * s, 0.61 * s, 0.61 * c);
    let (mut y, mut pending) = (Vector2::new(330.0, 275.0), Vector2::zeros());
    let lost = |n: u64| (400..430).contains(&n) || n.is_multiple_of(97);
    // (Filled without allocating: its room is taken before the count starts.)
    let mut seen: Vec<(ServoStatus, bool, usize)> = Vec::with_capacity(1200);
    let mut counted = None;
    for n in 0..1200u64 {
        if n == 300 {
            counted = Some(ALLOCS.load(Ordering::Relaxed));
        }
        let yv = [y[0], y[1]];
        let st = servo.step(n as f64 * period, (!lost(n)).then_some(&yv[..])).unwrap();
        if n >= 300 {
            seen.push((st.status, st.resumed, st.control.k));
        }
        let u = Vector2::new(st.control.u[0], st.control.u[1]);
        y += kp * pending * period;
        pending = u;
    }
    let during = ALLOCS.load(Ordering::Relaxed) - counted.unwrap();
    assert_eq!(during, 0, "{during} allocations in 900 steps");
    for want in [ServoStatus::Tracking, ServoStatus::Holding, ServoStatus::Coasting] {
        assert!(seen.iter().any(|s| s.0 == want), "no {want:?} step");
    }
    assert!(seen.iter().any(|s| s.1), "no resume");
    assert!(servo.last().control.k >= 2, "the monitor never switched: k = {}", servo.last().control.k);
}
