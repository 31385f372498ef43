//! A run's measurement and its lanes: the rendered sensor ([`sensor`]: the tracker's half and
//! the renderer as the loop's `Sensor`) and the lock-step lane every batched driver steps
//! ([`lockstep`]). Knows the pictures, the scenario's settings and the loop; no files.

pub mod lockstep;
pub mod sensor;
