//! The paper's figures, drawn from a run's `log.csv` (so `smc-servo plot DIR` and `run` share
//! this code): Fig. 3 (φ_m and |e|, switch instants), Fig. 4 (e and u), Fig. 5 (reference and
//! measured trajectory in the image plane), and ψ(t), q(t) (`paper`); a sweep's figures
//! (`sweep`). PNG through plotters' bitmap backend with an embedded font (DejaVu Sans), so
//! no system font is needed.

use std::path::{Path, PathBuf};

use plotters::prelude::*;

use crate::Error;
use crate::report::output::log::{LogRow, RowExtra};

mod paper;
mod sweep;

use paper::{fig3, fig4, fig5, psi};
pub use sweep::{BandPoint, series_colour, sweep_bars, sweep_lines, sweep_rates, sweep_scatter};

static FONT: &[u8] = include_bytes!("../../../assets/fonts/DejaVuSans.ttf");
const W: u32 = 1000;
const H: u32 = 700;

/// The columns of `log.csv` the figures need, one entry per plotted row; vectors per component
/// (l of them: 2 for the visual servo, any l for other plants).
#[derive(Debug, Default, Clone)]
pub struct Series {
    /// Time of each row, s.
    pub t: Vec<f64>,
    /// y_i per row; None on a lost frame.
    pub y: Vec<Vec<Option<f64>>>,
    /// y_m,i per row.
    pub ym: Vec<Vec<f64>>,
    /// e_i per row.
    pub e: Vec<Vec<f64>>,
    /// u_i per row.
    pub u: Vec<Vec<f64>>,
    /// |e| per row.
    pub e_norm: Vec<f64>,
    /// φ_m per row (None where the controller has no monitoring function).
    pub phi: Vec<Option<f64>>,
    /// Pre-compensator index per row.
    pub q: Vec<f64>,
    /// Switch count per row.
    pub k: Vec<u64>,
    /// ψ(t), only in visual-servo logs.
    pub psi: Option<Vec<f64>>,
}

/// The most rows a figure draws. A longer log is thinned to every 2ʲ-th row as it is read (a
/// row where the switch count changes is always kept), so reading and drawing stay bounded in
/// memory and time whatever the run's length. The paper's 40 s run has 1 201 rows.
pub const MAX_ROWS: usize = 100_000;

impl Series {
    fn new(l: usize, psi: bool) -> Self {
        Series {
            y: vec![Vec::new(); l],
            ym: vec![Vec::new(); l],
            e: vec![Vec::new(); l],
            u: vec![Vec::new(); l],
            psi: psi.then(Vec::new),
            ..Series::default()
        }
    }

    fn push(&mut self, r: &LogRow) {
        self.t.push(r.t);
        for i in 0..self.ym.len() {
            self.y[i].push(r.y.as_ref().map(|y| y[i]));
            self.ym[i].push(r.ym[i]);
            self.e[i].push(r.e[i]);
            self.u[i].push(r.u[i]);
        }
        self.e_norm.push(r.e_norm);
        self.phi.push(r.phi_m);
        self.q.push(r.q as f64);
        self.k.push(r.k as u64);
        if let (Some(v), RowExtra::VisualServo { psi, .. }) = (self.psi.as_mut(), &r.extra) {
            v.push(*psi);
        }
    }

    /// Keep every other row (and every row where k changes).
    fn thin(&mut self) {
        let keep: Vec<bool> = (0..self.t.len()).map(|i| i % 2 == 0 || (i > 0 && self.k[i] != self.k[i - 1])).collect();
        fn retain<T>(v: &mut Vec<T>, keep: &[bool]) {
            let mut it = keep.iter();
            v.retain(|_| *it.next().unwrap_or(&true));
        }
        retain(&mut self.t, &keep);
        for i in 0..self.ym.len() {
            retain(&mut self.y[i], &keep);
            retain(&mut self.ym[i], &keep);
            retain(&mut self.e[i], &keep);
            retain(&mut self.u[i], &keep);
        }
        retain(&mut self.e_norm, &keep);
        retain(&mut self.phi, &keep);
        retain(&mut self.q, &keep);
        retain(&mut self.k, &keep);
        if let Some(p) = self.psi.as_mut() {
            retain(p, &keep);
        }
    }
}

/// What was read from a log.
#[derive(Debug, Clone)]
pub struct LogRead {
    /// The rows read (thinned to at most about [`MAX_ROWS`]).
    pub series: Series,
    /// Rows in the file (before thinning).
    pub rows: u64,
    /// Some(line) when the file ended in a partial or malformed row (an interrupted run): the
    /// rows before it are used.
    pub truncated_at: Option<usize>,
}

/// Read `log.csv` for the figures (see [`crate::report::output::log::read`]).
pub fn read_log(path: &Path) -> Result<LogRead, Error> {
    let mut s: Option<Series> = None;
    let (mut stride, mut n) = (1u64, 0u64);
    let mut last_k = None;
    let report = crate::report::output::log::read(path, |r| {
        let s = s.get_or_insert_with(|| Series::new(r.ym.len(), matches!(r.extra, RowExtra::VisualServo { .. })));
        if n.is_multiple_of(stride) || last_k.is_some_and(|k| k != r.k) {
            s.push(&r);
            if s.t.len() >= 2 * MAX_ROWS {
                s.thin();
                stride *= 2;
            }
        }
        last_k = Some(r.k);
        n += 1;
    })?;
    let series = s.unwrap_or_else(|| Series::new(report.kind.dim(), report.kind.is_visual_servo()));
    Ok(LogRead { series, rows: report.rows, truncated_at: report.truncated_at })
}

fn register_font() -> Result<(), Error> {
    static ONCE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *ONCE.get_or_init(|| plotters::style::register_font("sans-serif", FontStyle::Normal, FONT).is_ok());
    if ok { Ok(()) } else { Err(Error::Runtime("embedded font could not be loaded".into())) }
}

fn perr<E: std::fmt::Display>(what: &str) -> impl Fn(E) -> Error + '_ {
    move |e| Error::Runtime(format!("plot {what}: {e}"))
}

fn range(vals: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::MAX, f64::MIN);
    for v in vals {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if lo > hi {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-6);
    (lo - pad, hi + pad)
}

fn save(buf: &[u8], w: u32, h: u32, path: &Path) -> Result<(), Error> {
    let img = image::RgbImage::from_raw(w, h, buf.to_vec()).ok_or_else(|| Error::Runtime("plot buffer".into()))?;
    img.save(path).map_err(|e| Error::Runtime(format!("{}: {e}", path.display())))
}

/// Draw the figures into `dir` (created if needed): Fig. 3 and Fig. 4 always; Fig. 5 and ψ(t)
/// for visual-servo logs (l = 2 with a ψ column; ψ(t) where ψ is known). `frame` is the image size for Fig. 5.
pub fn draw_all(s: &Series, dir: &Path, frame: (u32, u32)) -> Result<Vec<PathBuf>, Error> {
    register_font()?;
    std::fs::create_dir_all(dir).map_err(|e| Error::Runtime(format!("{}: {}", dir.display(), crate::io_reason(&e))))?;
    let mut out = vec![dir.join("fig3_monitor.png"), dir.join("fig4_error_control.png")];
    fig3(s, &out[0])?;
    fig4(s, &out[1])?;
    if let (Some(psi_series), 2) = (&s.psi, s.y.len()) {
        out.push(dir.join("fig5_trajectory.png"));
        fig5(s, &out[2], frame)?;
        // (An external rig that does not know its camera's angle has no ψ to draw.)
        if psi_series.iter().all(|p| p.is_finite()) {
            out.push(dir.join("psi.png"));
            psi(s, psi_series, &out[3])?;
        }
    }
    Ok(out)
}
