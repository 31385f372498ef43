//! The paper's figures, drawn from a run's `log.csv` (so `smc-servo plot DIR` and `run` share
//! this code): Fig. 3 (φ_m and |e|, switch instants), Fig. 4 (e and u), Fig. 5 (reference and
//! measured trajectory in the image plane), and ψ(t), q(t). PNG through plotters' bitmap
//! backend with an embedded font (DejaVu Sans), so no system font is needed.

use std::path::{Path, PathBuf};

use plotters::prelude::*;

use crate::Error;

static FONT: &[u8] = include_bytes!("../assets/fonts/DejaVuSans.ttf");
const W: u32 = 1000;
const H: u32 = 700;

/// The columns of `log.csv` the figures need, one entry per frame.
#[derive(Debug, Default, Clone)]
pub struct Series {
    pub t: Vec<f64>,
    pub y: Vec<Option<(f64, f64)>>,
    pub ym: Vec<(f64, f64)>,
    pub e: Vec<(f64, f64)>,
    pub e_norm: Vec<f64>,
    pub phi: Vec<f64>,
    pub q: Vec<f64>,
    pub k: Vec<u64>,
    pub u: Vec<(f64, f64)>,
    pub psi: Vec<f64>,
}

/// What was read from a log.
#[derive(Debug, Clone)]
pub struct LogRead {
    pub series: Series,
    /// Some(row) when the file ended in a partial or malformed row (an interrupted run): the
    /// rows before it are used.
    pub truncated_at: Option<usize>,
}

/// Read `log.csv`. A missing file or a bad header is an input error; a bad row stops the read
/// there (reported in `truncated_at`).
pub fn read_log(path: &Path) -> Result<LogRead, Error> {
    let show = path.display();
    let mut rdr = csv::ReaderBuilder::new()
        .flexible(true)
        .from_path(path)
        .map_err(|e| Error::Input(format!("{show}: {}", csv_reason(&e))))?;
    let headers = rdr.headers().map_err(|e| Error::Input(format!("{show}: {}", csv_reason(&e))))?.clone();
    let col = |name: &str| {
        headers.iter().position(|h| h == name).ok_or_else(|| Error::Input(format!("{show}: no column `{name}`")))
    };
    let names = ["t", "y1", "y2", "ym1", "ym2", "e1", "e2", "e_norm", "phi_m", "q", "k", "u1", "u2", "psi"];
    let idx: Vec<usize> = names.iter().map(|n| col(n)).collect::<Result<_, _>>()?;
    let mut s = Series::default();
    let mut truncated_at = None;
    for (row, rec) in rdr.records().enumerate() {
        let parsed = rec.ok().filter(|r| r.len() == headers.len()).and_then(|r| {
            let num = |i: usize| r.get(idx[i]).and_then(|v| v.parse::<f64>().ok()).filter(|v| v.is_finite());
            let y = match (num(1), num(2)) {
                (Some(a), Some(b)) => Some(Some((a, b))),
                // An empty y is a lost frame; anything else unreadable is a bad row.
                _ if r.get(idx[1]) == Some("") && r.get(idx[2]) == Some("") => Some(None),
                _ => None,
            }?;
            Some((
                num(0)?,
                y,
                (num(3)?, num(4)?),
                (num(5)?, num(6)?),
                num(7)?,
                num(8)?,
                num(9)?,
                num(10)? as u64,
                (num(11)?, num(12)?),
                num(13)?,
            ))
        });
        let Some((t, y, ym, e, en, phi, q, k, u, psi)) = parsed else {
            truncated_at = Some(row + 2); // file line: header is line 1
            break;
        };
        s.t.push(t);
        s.y.push(y);
        s.ym.push(ym);
        s.e.push(e);
        s.e_norm.push(en);
        s.phi.push(phi);
        s.q.push(q);
        s.k.push(k);
        s.u.push(u);
        s.psi.push(psi);
    }
    Ok(LogRead { series: s, truncated_at })
}

fn csv_reason(e: &csv::Error) -> String {
    match e.kind() {
        csv::ErrorKind::Io(io) => crate::io_reason(io),
        _ => e.to_string(),
    }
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

/// Draw the four figures into `dir` (created if needed). `frame` is the image size for Fig. 5.
pub fn draw_all(s: &Series, dir: &Path, frame: (u32, u32)) -> Result<Vec<PathBuf>, Error> {
    register_font()?;
    std::fs::create_dir_all(dir).map_err(|e| Error::Runtime(format!("{}: {}", dir.display(), crate::io_reason(&e))))?;
    let out = vec![
        dir.join("fig3_monitor.png"),
        dir.join("fig4_error_control.png"),
        dir.join("fig5_trajectory.png"),
        dir.join("psi.png"),
    ];
    fig3(s, &out[0])?;
    fig4(s, &out[1])?;
    fig5(s, &out[2], frame)?;
    psi(s, &out[3])?;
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
        let top = s.phi.iter().chain(&s.e_norm).cloned().fold(1.0, f64::max) * 1.08;
        let mut c = ChartBuilder::on(&root)
            .caption("Monitoring function φm and error norm |e|  (paper Fig. 3)", ("sans-serif", 24))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d(t_range(s), 0.0..top)
            .map_err(&e)?;
        c.configure_mesh().x_desc("t [s]").y_desc("[px]").label_style(("sans-serif", 16)).draw().map_err(&e)?;
        let pts = |v: &[f64]| s.t.iter().cloned().zip(v.iter().cloned()).collect::<Vec<_>>();
        c.draw_series(LineSeries::new(pts(&s.phi), RED.stroke_width(2)))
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

/// A panel: title, unit, and up to two named series (an empty series is skipped).
type Panel<'a> = (&'a str, &'a str, [(&'a str, Vec<f64>); 2]);

/// Two stacked panels of two series each against t.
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
            for ((name, v), colour) in series.into_iter().zip([RED, BLUE]).filter(|((_, v), _)| !v.is_empty()) {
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

/// Fig. 4: e₁, e₂ and u₁, u₂ against t.
fn fig4(s: &Series, path: &Path) -> Result<(), Error> {
    two_panels(
        path,
        &s.t,
        [
            (
                "image error e",
                "[px]",
                [("e1", s.e.iter().map(|e| e.0).collect()), ("e2", s.e.iter().map(|e| e.1).collect())],
            ),
            (
                "control u",
                "[mm/s]",
                [("u1", s.u.iter().map(|u| u.0).collect()), ("u2", s.u.iter().map(|u| u.1).collect())],
            ),
        ],
        "Image error and control signal  (paper Fig. 4)",
    )
}

/// ψ(t) and q(t).
fn psi(s: &Series, path: &Path) -> Result<(), Error> {
    two_panels(
        path,
        &s.t,
        [
            ("camera angle ψ", "[rad]", [("ψ", s.psi.clone()), ("", Vec::new())]),
            ("pre-compensator index q", "", [("q", s.q.clone()), ("", Vec::new())]),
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
        c.draw_series(LineSeries::new(s.ym.iter().cloned(), BLUE.stroke_width(2)))
            .map_err(&e)?
            .label("reference ym")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(2)));
        // Measured: broken where the target was lost.
        let mut segs: Vec<Vec<(f64, f64)>> = vec![Vec::new()];
        for y in &s.y {
            match y {
                Some(p) => segs.last_mut().map(|v| v.push(*p)).unwrap_or(()),
                None => segs.push(Vec::new()),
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
