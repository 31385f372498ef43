//! What the studies of `docs/guide/faults.md` share (`look_alike_study`, `occlusion_study`): their
//! draws and their scenario.

use smc_servo::scenario::{self, Scenario};

/// SplitMix64: a study's draws, the same on every platform.
pub struct Draws(pub u64);

impl Draws {
    pub fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }

    pub fn between(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.uniform()
    }
}

/// `paper-fixed` at ψ with the settings `sets`.
pub fn scenario_at(psi: f64, sets: &[String]) -> Result<Scenario, smc_servo::Error> {
    let mut all = vec!["camera.psi.events=[]".to_string(), format!("camera.psi.initial={psi}")];
    all.extend_from_slice(sets);
    scenario::builtin("paper-fixed")?.with_overrides(&all)
}
