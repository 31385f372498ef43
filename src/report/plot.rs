//! The paper's figures, drawn from a run's `log.csv` (so `smc-servo plot DIR` and `run` share
//! this code): Fig. 3 (φ_m and |e|, switch instants), Fig. 4 (e and u), Fig. 5 (reference and
//! measured trajectory in the image plane), and ψ(t), q(t). PNG through plotters' bitmap
//! backend with an embedded font (DejaVu Sans), so no system font is needed.

use std::path::{Path, PathBuf};

use plotters::prelude::*;

use crate::Error;
use crate::report::output::log::{LogRow, RowExtra};

static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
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

fn t_range(s: &Series) -> std::ops::Range<f64> {
    let end = s.t.last().copied().unwrap_or(1.0).max(1e-3);
    0.0..end
}

/// Fig. 3: φ_m and |e| against t, switch instants marked with the new index.
fn fig3(s: &Series, path: &Path) -> Result<(), Error> {
    let mut buf = vec![255u8; (W * H * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (W, H)).into_drawing_area();
        let e = perr("fig3");
        let top = s.phi.iter().flatten().chain(&s.e_norm).cloned().fold(1.0, f64::max) * 1.08;
        let mut c = ChartBuilder::on(&root)
            .caption("Monitoring function φm and error norm |e|  (paper Fig. 3)", ("sans-serif", 24))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d(t_range(s), 0.0..top)
            .map_err(&e)?;
        let unit = if s.psi.is_some() { "[px]" } else { "" };
        c.configure_mesh().x_desc("t [s]").y_desc(unit).label_style(("sans-serif", 16)).draw().map_err(&e)?;
        let pts = |v: &[f64]| s.t.iter().cloned().zip(v.iter().cloned()).collect::<Vec<_>>();
        let phi: Vec<(f64, f64)> = s.t.iter().zip(&s.phi).filter_map(|(t, p)| Some((*t, (*p)?))).collect();
        c.draw_series(LineSeries::new(phi, RED.stroke_width(2)))
            .map_err(&e)?
            .label("φm")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED.stroke_width(2)));
        c.draw_series(LineSeries::new(pts(&s.e_norm), BLUE.stroke_width(2)))
            .map_err(&e)?
            .label("|e|")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(2)));
        // Switches: where k increments; label with the new pre-compensator index, staggered in
        // height because switches can come a fraction of a second apart.
        let mut n = 0;
        for i in 1..s.k.len() {
            if s.k[i] > s.k[i - 1] {
                let t = s.t[i];
                let h = top * (0.97 - 0.055 * (n % 4) as f64);
                c.draw_series(std::iter::once(PathElement::new(vec![(t, 0.0), (t, h)], BLACK.mix(0.5)))).map_err(&e)?;
                c.draw_series(std::iter::once(Text::new(
                    format!("{}: S{}", s.k[i], s.q[i] as i64),
                    (t, h),
                    ("sans-serif", 15).into_font().color(&BLACK),
                )))
                .map_err(&e)?;
                n += 1;
            }
        }
        c.configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 18))
            .draw()
            .map_err(&e)?;
        root.present().map_err(&e)?;
    }
    save(&buf, W, H, path)
}

/// A panel: title, unit, and named series.
type Panel<'a> = (&'a str, &'a str, Vec<(String, Vec<f64>)>);

/// Two stacked panels of series against t.
fn two_panels(path: &Path, t: &[f64], panels: [Panel<'_>; 2], caption: &str) -> Result<(), Error> {
    let mut buf = vec![255u8; (W * H * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (W, H)).into_drawing_area();
        let e = perr("figure");
        let root = root.titled(caption, ("sans-serif", 24)).map_err(&e)?;
        let areas = root.split_evenly((2, 1));
        let tr = 0.0..t.last().copied().unwrap_or(1.0).max(1e-3);
        for (area, (title, unit, series)) in areas.iter().zip(panels) {
            let (lo, hi) = range(series.iter().flat_map(|(_, v)| v.iter().cloned()));
            let mut c = ChartBuilder::on(area)
                .caption(title, ("sans-serif", 18))
                .margin(10)
                .x_label_area_size(40)
                .y_label_area_size(60)
                .build_cartesian_2d(tr.clone(), lo..hi)
                .map_err(&e)?;
            c.configure_mesh().x_desc("t [s]").y_desc(unit).label_style(("sans-serif", 14)).draw().map_err(&e)?;
            let palette = [RED, BLUE, GREEN, MAGENTA, CYAN, BLACK];
            for (i, (name, v)) in series.into_iter().enumerate() {
                let colour = palette[i % palette.len()];
                c.draw_series(LineSeries::new(t.iter().cloned().zip(v), colour.stroke_width(1)))
                    .map_err(&e)?
                    .label(name)
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2)));
            }
            c.configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .label_font(("sans-serif", 16))
                .draw()
                .map_err(&e)?;
        }
        root.present().map_err(&e)?;
    }
    save(&buf, W, H, path)
}

/// Fig. 4: e_i and u_i against t.
fn fig4(s: &Series, path: &Path) -> Result<(), Error> {
    let named =
        |p: &str, v: &[Vec<f64>]| v.iter().enumerate().map(|(i, x)| (format!("{p}{}", i + 1), x.clone())).collect();
    two_panels(
        path,
        &s.t,
        [("error e", "", named("e", &s.e)), ("control u", "", named("u", &s.u))],
        "Tracking error and control signal  (paper Fig. 4)",
    )
}

/// ψ(t) and q(t).
fn psi(s: &Series, psi: &[f64], path: &Path) -> Result<(), Error> {
    two_panels(
        path,
        &s.t,
        [
            ("camera angle ψ", "[rad]", vec![("ψ".into(), psi.to_vec())]),
            ("pre-compensator index q", "", vec![("q".into(), s.q.clone())]),
        ],
        "Camera angle and pre-compensator",
    )
}

/// Fig. 5: reference and measured trajectory in the image plane, image axes as in a picture
/// (y down), the frame's outline shown.
fn fig5(s: &Series, path: &Path, (fw, fh): (u32, u32)) -> Result<(), Error> {
    let (pw, ph) = (960u32, 760u32);
    let mut buf = vec![255u8; (pw * ph * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (pw, ph)).into_drawing_area();
        let e = perr("fig5");
        let (fw, fh) = (fw as f64, fh as f64);
        let mut c = ChartBuilder::on(&root)
            .caption("Trajectory in the image plane  (paper Fig. 5)", ("sans-serif", 24))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d(-10.0..fw + 10.0, fh + 10.0..-10.0)
            .map_err(&e)?;
        c.configure_mesh().x_desc("y1 [px]").y_desc("y2 [px]").label_style(("sans-serif", 16)).draw().map_err(&e)?;
        c.draw_series(std::iter::once(PathElement::new(
            vec![(0.0, 0.0), (fw, 0.0), (fw, fh), (0.0, fh), (0.0, 0.0)],
            BLACK.stroke_width(2),
        )))
        .map_err(&e)?
        .label("frame")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
        c.draw_series(LineSeries::new(s.ym[0].iter().cloned().zip(s.ym[1].iter().cloned()), BLUE.stroke_width(2)))
            .map_err(&e)?
            .label("reference ym")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(2)));
        // Measured: broken where the target was lost.
        let mut segs: Vec<Vec<(f64, f64)>> = vec![Vec::new()];
        for (a, b) in s.y[0].iter().zip(&s.y[1]) {
            match (a, b) {
                (Some(a), Some(b)) => segs.last_mut().map(|v| v.push((*a, *b))).unwrap_or(()),
                _ => segs.push(Vec::new()),
            }
        }
        let mut first = true;
        for seg in segs.into_iter().filter(|v| v.len() > 1) {
            let drawn = c.draw_series(LineSeries::new(seg, RED.stroke_width(1))).map_err(&e)?;
            if first {
                drawn
                    .label("measured y")
                    .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED.stroke_width(2)));
                first = false;
            }
        }
        c.configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 16))
            .draw()
            .map_err(&e)?;
        root.present().map_err(&e)?;
    }
    save(&buf, pw, ph, path)
}

/// The colour of a sweep series, the same in every plot: by the controller kind among its
/// ` · `-separated parts (the order of [`crate::scenario::CONTROLLER_KINDS`]), else by its name.
pub fn series_colour(name: &str) -> RGBColor {
    const PALETTE: [RGBColor; 9] = [
        RGBColor(214, 39, 40),
        RGBColor(127, 127, 127),
        RGBColor(31, 119, 180),
        RGBColor(44, 160, 44),
        RGBColor(148, 103, 189),
        RGBColor(255, 127, 14),
        RGBColor(23, 190, 207),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
    ];
    let kinds = crate::scenario::CONTROLLER_KINDS;
    let k = name.split(" · ").find_map(|part| kinds.iter().position(|k| *k == part)).unwrap_or_else(|| {
        kinds.len() + name.bytes().fold(0usize, |h, b| h.wrapping_mul(31).wrapping_add(b as usize)) % 2
    });
    PALETTE[k % PALETTE.len()]
}

/// One point of a sweep line: x, the median over seeds and the band around it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BandPoint {
    /// The axis value.
    pub x: f64,
    /// The median.
    pub mid: f64,
    /// The band's lower edge.
    pub lo: f64,
    /// The band's upper edge.
    pub hi: f64,
}

/// Draw a marker of shape `k` (circle, triangle, square, cross, …) at `p`.
fn marker<DB: DrawingBackend>(
    c: &mut ChartContext<
        '_,
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::combinators::LogCoord<f64>>,
    >,
    k: usize,
    pts: &[(f64, f64)],
    colour: RGBColor,
) -> Result<(), String> {
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    match k % 4 {
        0 => c.draw_series(pts.iter().map(|&p| Circle::new(p, 4, colour.filled()))).map(|_| ()).map_err(e),
        1 => c.draw_series(pts.iter().map(|&p| TriangleMarker::new(p, 5, colour.filled()))).map(|_| ()).map_err(e),
        2 => c
            .draw_series(pts.iter().map(|&p| EmptyElement::at(p) + Rectangle::new([(-4, -4), (4, 4)], colour.filled())))
            .map(|_| ())
            .map_err(e),
        _ => c.draw_series(pts.iter().map(|&p| Cross::new(p, 5, colour.stroke_width(2)))).map(|_| ()).map_err(e),
    }
}

/// A sweep's true-error RMS against a numeric axis: per series the median over seeds (line and
/// markers) and its inter-quartile band, log scale; the success threshold as a line. A series'
/// colour is its controller's ([`series_colour`]); series of one colour differ by marker.
pub fn sweep_lines(
    series: &[(String, Vec<BandPoint>)],
    x_label: &str,
    threshold: f64,
    path: &Path,
) -> Result<(), Error> {
    register_font()?;
    let mut buf = vec![255u8; (W * H * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (W, H)).into_drawing_area();
        let e = perr("sweep");
        let xs = series.iter().flat_map(|(_, p)| p.iter().map(|q| q.x));
        let (x0, x1) = range(xs);
        let flat: Vec<(String, Vec<(f64, f64)>)> = series
            .iter()
            .map(|(n, p)| (n.clone(), p.iter().flat_map(|b| [(b.x, b.lo), (b.x, b.hi)]).collect()))
            .collect();
        let (lo, hi) = px_range(&flat, threshold);
        // A margin on x so that the last tick and marker are not cut.
        let pad = ((x1 - x0) * 0.03).max(1e-9);
        let mut c = ChartBuilder::on(&root)
            .caption(
                "True-error RMS over the last 10 s: median over seeds, band: inter-quartile range",
                ("sans-serif", 20),
            )
            .margin(20)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d(x0 - pad..x1 + pad, (lo..hi).log_scale())
            .map_err(&e)?;
        c.configure_mesh()
            .x_desc(x_label)
            .y_desc("true-error RMS [px]")
            .y_labels(20)
            .y_label_formatter(&px_label)
            .label_style(("sans-serif", 16))
            .draw()
            .map_err(&e)?;
        c.draw_series(LineSeries::new([(x0, threshold), (x1, threshold)], BLACK.mix(0.4).stroke_width(1)))
            .map_err(&e)?
            .label(format!("success < {threshold} px"))
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.mix(0.4)));
        let mut shapes: std::collections::HashMap<(u8, u8, u8), usize> = std::collections::HashMap::new();
        for (name, pts) in series {
            let colour = series_colour(name);
            let shape = shapes.entry((colour.0, colour.1, colour.2)).or_insert(0);
            let k = *shape;
            *shape += 1;
            let clip = |v: f64| v.max(lo);
            if pts.len() > 1 {
                let band: Vec<(f64, f64)> =
                    pts.iter().map(|b| (b.x, clip(b.hi))).chain(pts.iter().rev().map(|b| (b.x, clip(b.lo)))).collect();
                c.draw_series(std::iter::once(Polygon::new(band, colour.mix(0.12).filled()))).map_err(&e)?;
            }
            let line: Vec<(f64, f64)> = pts.iter().map(|b| (b.x, clip(b.mid))).collect();
            c.draw_series(LineSeries::new(line.clone(), colour.stroke_width(2)))
                .map_err(&e)?
                .label(name.clone())
                .legend(move |(x, y)| {
                    EmptyElement::at((x, y))
                        + PathElement::new(vec![(0, 0), (20, 0)], colour.stroke_width(2))
                        + Circle::new((10, 0), if k == 0 { 3 } else { 0 }, colour.filled())
                        + Text::new(
                            ["", "▲", "■", "✕"][k % 4].to_string(),
                            (24, -8),
                            ("sans-serif", 12).into_font().color(&colour),
                        )
                });
            marker(&mut c, k, &line, colour).map_err(|m| Error::Runtime(format!("sweep plot: {m}")))?;
        }
        c.configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 15))
            .draw()
            .map_err(&e)?;
        root.present().map_err(&e)?;
    }
    save(&buf, W, H, path)
}

/// Success rates against a numeric axis, per series: the rate and its 90 % Wilson score
/// interval as a bar; colours as in [`sweep_lines`].
pub fn sweep_rates(series: &[(String, Vec<BandPoint>)], x_label: &str, path: &Path) -> Result<(), Error> {
    register_font()?;
    let mut buf = vec![255u8; (W * H * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (W, H)).into_drawing_area();
        let e = perr("sweep");
        let (x0, x1) = range(series.iter().flat_map(|(_, p)| p.iter().map(|q| q.x)));
        let pad = ((x1 - x0) * 0.03).max(1e-9);
        let mut c = ChartBuilder::on(&root)
            .caption("Success rate per axis value (bars: 90 % Wilson interval)", ("sans-serif", 20))
            .margin(20)
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d(x0 - pad..x1 + pad, -2.0..102.0)
            .map_err(&e)?;
        c.configure_mesh()
            .x_desc(x_label)
            .y_desc("success [% of runs]")
            .label_style(("sans-serif", 16))
            .draw()
            .map_err(&e)?;
        let n = series.len().max(1) as f64;
        for (j, (name, pts)) in series.iter().enumerate() {
            let colour = series_colour(name);
            // Series side by side around each x, so that equal rates do not hide each other.
            let dx = pad * 0.6 * (j as f64 - (n - 1.0) / 2.0) / n.max(1.0);
            let line: Vec<(f64, f64)> = pts.iter().map(|b| (b.x + dx, 100.0 * b.mid)).collect();
            c.draw_series(LineSeries::new(line.clone(), colour.stroke_width(2)))
                .map_err(&e)?
                .label(name.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2)));
            c.draw_series(pts.iter().map(|b| {
                PathElement::new(
                    vec![(b.x + dx, 100.0 * b.lo), (b.x + dx, 100.0 * b.hi)],
                    colour.mix(0.6).stroke_width(2),
                )
            }))
            .map_err(&e)?;
            c.draw_series(line.iter().map(|&p| Circle::new(p, 3, colour.filled()))).map_err(&e)?;
        }
        c.configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 15))
            .draw()
            .map_err(&e)?;
        root.present().map_err(&e)?;
    }
    save(&buf, W, H, path)
}

/// A sweep's true-error RMS of every run against the misalignment of its final S_q (the angle
/// of K_p S_q's eigenvalues, 0° aligned, 90° the edge of the Hurwitz cone), one colour per group
/// of categorical values, log scale; the success threshold as a line.
pub fn sweep_scatter(series: &[(String, Vec<(f64, f64)>)], threshold: f64, path: &Path) -> Result<(), Error> {
    register_font()?;
    let mut buf = vec![255u8; (W * H * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (W, H)).into_drawing_area();
        let e = perr("sweep");
        let (lo, hi) = px_range(series, threshold);
        let mut c = ChartBuilder::on(&root)
            .caption("True-error RMS against the final S_q's misalignment", ("sans-serif", 24))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..180.0, (lo..hi).log_scale())
            .map_err(&e)?;
        c.configure_mesh()
            .x_desc("misalignment: |arg λ(K_p S_q)| at the end [°]")
            .y_desc("[px]")
            .y_labels(20)
            .y_label_formatter(&px_label)
            .label_style(("sans-serif", 16))
            .draw()
            .map_err(&e)?;
        c.draw_series(LineSeries::new([(0.0, threshold), (180.0, threshold)], BLACK.mix(0.4).stroke_width(1)))
            .map_err(&e)?
            .label(format!("success < {threshold} px"))
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.mix(0.4)));
        c.draw_series(LineSeries::new([(90.0, lo), (90.0, hi)], BLACK.mix(0.25).stroke_width(1))).map_err(&e)?;
        for (name, pts) in series {
            let colour = series_colour(name);
            c.draw_series(pts.iter().map(|&(x, y)| Circle::new((x, y.max(1e-3)), 3, colour.mix(0.7).filled())))
                .map_err(&e)?
                .label(name.clone())
                .legend(move |(x, y)| Circle::new((x + 10, y), 4, colour.filled()));
        }
        c.configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 16))
            .draw()
            .map_err(&e)?;
        root.present().map_err(&e)?;
    }
    save(&buf, W, H, path)
}

/// A sweep's success rate per group of categorical values: a horizontal bar per group, the
/// group's name on its left, the image as tall as the groups need (readable with dozens).
pub fn sweep_bars(groups: &[(String, f64)], path: &Path) -> Result<(), Error> {
    register_font()?;
    let n = groups.len().max(1);
    let h = H.max(90 + 26 * n as u32);
    let longest = groups.iter().map(|g| g.0.chars().count()).max().unwrap_or(3) as u32;
    let mut buf = vec![255u8; (W * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (W, h)).into_drawing_area();
        let e = perr("sweep");
        let mut c = ChartBuilder::on(&root)
            .caption("Success rate", ("sans-serif", 24))
            .margin(15)
            .x_label_area_size(50)
            .y_label_area_size((9 * longest + 20).min(W / 2))
            .build_cartesian_2d(0.0..112.0, 0.0..n as f64)
            .map_err(&e)?;
        let names: Vec<String> = groups.iter().map(|g| g.0.clone()).collect();
        c.configure_mesh()
            .disable_y_mesh()
            .y_labels(n * 2 + 1)
            .y_label_formatter(&|y| {
                // Row i (from the top) spans [n − 1 − i, n − i].
                let k = y.floor() as usize;
                if (y - k as f64 - 0.5).abs() < 0.26 && k < n {
                    names.get(n - 1 - k).cloned().unwrap_or_default()
                } else {
                    String::new()
                }
            })
            .x_desc("[% of runs]")
            .label_style(("sans-serif", 15))
            .draw()
            .map_err(&e)?;
        let row = |i: usize| (n - 1 - i) as f64;
        c.draw_series(groups.iter().enumerate().map(|(i, (_, rate))| {
            Rectangle::new(
                [(0.0, row(i) + 0.15), (rate * 100.0, row(i) + 0.85)],
                series_colour(&groups[i].0).mix(0.8).filled(),
            )
        }))
        .map_err(&e)?;
        c.draw_series(groups.iter().enumerate().map(|(i, (_, rate))| {
            Text::new(format!("{:.1} %", rate * 100.0), (rate * 100.0 + 1.0, row(i) + 0.7), ("sans-serif", 15))
        }))
        .map_err(&e)?;
        root.present().map_err(&e)?;
    }
    save(&buf, W, h, path)
}

/// The log-scale px axis of a sweep plot: from just below the power of ten under the smallest
/// value (and the threshold), so that every decade shown gets labels (plotters labels from the
/// first power of ten above the start, which rounding can put a decade too high when the
/// start is one exactly), to a quarter above the largest (at least 1 px).
fn px_range(series: &[(String, Vec<(f64, f64)>)], threshold: f64) -> (f64, f64) {
    let ys = series.iter().flat_map(|(_, p)| p.iter().map(|q| q.1.max(1e-3)));
    let (lo, hi) = ys.fold((threshold, 1.0f64), |(lo, hi), y| (lo.min(y), hi.max(y)));
    (10f64.powf((lo * 0.8).log10().floor()) * 0.999, hi * 1.25)
}

/// A log axis's label: two significant digits, no float noise (0.7, not 0.70000000001).
fn px_label(v: &f64) -> String {
    let digits = (1 - v.abs().max(1e-9).log10().floor() as i32).max(0) as usize;
    format!("{v:.digits$}")
}
