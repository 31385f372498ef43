//! The paper's figures of one run: Fig. 3, Fig. 4, Fig. 5 and ψ(t).

use std::path::Path;

use plotters::prelude::*;

use super::{H, Series, W, perr, range, save};
use crate::Error;

fn t_range(s: &Series) -> std::ops::Range<f64> {
    let end = s.t.last().copied().unwrap_or(1.0).max(1e-3);
    0.0..end
}

/// Fig. 3: φ_m and |e| against t, switch instants marked with the new index.
pub(super) fn fig3(s: &Series, path: &Path) -> Result<(), Error> {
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
pub(super) fn fig4(s: &Series, path: &Path) -> Result<(), Error> {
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
pub(super) fn psi(s: &Series, psi: &[f64], path: &Path) -> Result<(), Error> {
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
pub(super) fn fig5(s: &Series, path: &Path, (fw, fh): (u32, u32)) -> Result<(), Error> {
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
