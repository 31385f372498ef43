//! A sweep's figures: lines with bands, success rates, scatter and bars, a colour per series.

use std::path::Path;

use plotters::prelude::*;

use super::{H, W, perr, range, register_font, save};
use crate::Error;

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
