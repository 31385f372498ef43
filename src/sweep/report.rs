//! The sweep's figures and its self-contained `report.html`, from `results.csv`.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::plan::{Axis, Plan};
use super::results::{Groups, ResultsHeader};
use crate::Error;
use crate::output;

/// `plots/true_rms.png` (true-error RMS against the first numeric axis, a line per group of
/// categorical values), `plots/success.png` (success rate per group) and `report.html` (one
/// self-contained page: the plots embedded, the summary table, the plan, the facts of the run),
/// all from `results.csv`.
pub fn figures_and_report(dir: &Path, plan: &Plan, facts: &str) -> Result<(), Error> {
    let text = std::fs::read_to_string(dir.join("results.csv"))
        .map_err(|e| Error::Runtime(format!("{}: {}", dir.join("results.csv").display(), crate::io_reason(&e))))?;
    let x_axis = plan.axes.iter().position(Axis::plottable);
    let cats: Vec<usize> = (0..plan.axes.len()).filter(|&k| !plan.axes[k].numeric()).collect();
    let mut groups = Groups::new(plan);
    // (series, x) → true-error RMS values.
    let mut points: BTreeMap<(String, u64), (f64, Vec<f64>)> = BTreeMap::new();
    // group → (misalignment, true-error RMS) of every run that has one.
    let mut misaligned: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
    let mut lines = text.lines();
    let header = ResultsHeader::read(plan, lines.next().unwrap_or(""))?;
    for line in lines {
        let index: u64 = line.split(',').next().and_then(|v| v.parse().ok()).unwrap_or(0);
        let row = header.row(index, line)?;
        groups.add(&row, plan.success_px);
        let (idx, _) = plan.point(index);
        // A list or table value (a whole `faults` list, say) is named by its place in the axis.
        let show = |k: usize| match &plan.axes[k].values[idx[k]] {
            toml::Value::Array(_) | toml::Value::Table(_) => format!("{} #{}", plan.axes[k].key, idx[k] + 1),
            _ => row.values[k].clone(),
        };
        let name = if cats.is_empty() {
            "all".to_string()
        } else {
            cats.iter().map(|&k| show(k)).collect::<Vec<_>>().join(" · ")
        };
        if let Some(o) = row.outcome
            && let Some(m) = o.misalignment_deg
        {
            misaligned.entry(name.clone()).or_default().push((m, o.true_error.0));
        }
        let (Some(ax), Some(o)) = (x_axis, row.outcome) else { continue };
        let x = plan.axes[ax].values[idx[ax]]
            .as_float()
            .or_else(|| plan.axes[ax].values[idx[ax]].as_integer().map(|i| i as f64))
            .unwrap_or(0.0);
        points.entry((name, idx[ax] as u64)).or_insert((x, Vec::new())).1.push(o.true_error.0);
    }
    let plots = dir.join("plots");
    std::fs::create_dir_all(&plots)
        .map_err(|e| Error::Runtime(format!("{}: {}", plots.display(), crate::io_reason(&e))))?;
    let mut images = Vec::new();
    if let Some(ax) = x_axis {
        let key = &plan.axes[ax].key;
        let degrees = key.contains("psi");
        let mut series: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
        for ((name, _), (x, mut v)) in points {
            v.sort_by(f64::total_cmp);
            let x = if degrees { x.to_degrees() } else { x };
            series.entry(name).or_default().push((x, v[v.len() / 2]));
        }
        let series: Vec<(String, Vec<(f64, f64)>)> = series.into_iter().collect();
        let label = if degrees { format!("{key} [°]") } else { key.clone() };
        let path = plots.join("true_rms.png");
        crate::plot::sweep_lines(&series, &label, plan.success_px, &path)?;
        images.push(("True-error RMS against ".to_string() + key, path));
    }
    if !misaligned.is_empty() {
        let series: Vec<(String, Vec<(f64, f64)>)> = misaligned.into_iter().collect();
        let path = plots.join("true_rms_vs_misalignment.png");
        crate::plot::sweep_scatter(&series, plan.success_px, &path)?;
        images.push(("True-error RMS against the final S_q's misalignment".to_string(), path));
    }
    let rates: Vec<(String, f64)> = groups
        .groups
        .iter()
        .map(|(k, (n, ok, _))| {
            (if k.is_empty() { "all".to_string() } else { k.join(" · ") }, *ok as f64 / (*n).max(1) as f64)
        })
        .collect();
    let path = plots.join("success.png");
    crate::plot::sweep_bars(&rates, &path)?;
    images.push(("Success rate".to_string(), path));
    let summary = groups.csv();
    output::write_atomic(&dir.join("report.html"), report_html(plan, facts, &summary, &images)?.as_bytes())
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}

/// The report page: nothing external (the PNGs inline as data URLs).
fn report_html(plan: &Plan, facts: &str, summary_csv: &str, images: &[(String, PathBuf)]) -> Result<String, Error> {
    let mut h = String::from(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>smc-servo sweep</title>\n<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}table{border-collapse:collapse}td,th{border:1px solid #bbb;padding:4px 8px;text-align:right}th{background:#eee}td:first-child,th:first-child{text-align:left}pre{background:#f6f6f6;padding:1em;overflow-x:auto}img{max-width:100%}</style></head><body>\n",
    );
    let _ = writeln!(h, "<h1>smc-servo sweep</h1>\n<p>{}</p>", escape(facts));
    let _ = writeln!(
        h,
        "<p>Success: the run ended normally and its true-error RMS over the last 10 s is below {} px.</p>",
        plan.success_px
    );
    h.push_str("<h2>Summary</h2>\n<table>\n");
    for (i, line) in summary_csv.lines().enumerate() {
        let cells: Vec<String> = csv::ReaderBuilder::new()
            .has_headers(false)
            .from_reader(line.as_bytes())
            .records()
            .next()
            .and_then(|r| r.ok())
            .map(|r| r.iter().map(escape).collect())
            .unwrap_or_default();
        let tag = if i == 0 { "th" } else { "td" };
        let _ = writeln!(h, "<tr>{}</tr>", cells.iter().map(|c| format!("<{tag}>{c}</{tag}>")).collect::<String>());
    }
    h.push_str("</table>\n");
    for (title, path) in images {
        let bytes =
            std::fs::read(path).map_err(|e| Error::Runtime(format!("{}: {}", path.display(), crate::io_reason(&e))))?;
        let _ = writeln!(
            h,
            "<h2>{}</h2>\n<img alt=\"{0}\" src=\"data:image/png;base64,{}\">",
            escape(title),
            base64(&bytes)
        );
    }
    let _ = writeln!(
        h,
        "<h2>Plan</h2>\n<pre>{}</pre>\n<p>Rows of every run: <code>results.csv</code>; groups: <code>summary.csv</code>.</p>\n</body></html>",
        escape(&plan.to_toml())
    );
    Ok(h)
}

/// Standard base64 (RFC 4648), for the report's inline images.
fn base64(bytes: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut s = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for c in bytes.chunks(3) {
        let n = (c[0] as u32) << 16 | (*c.get(1).unwrap_or(&0) as u32) << 8 | *c.get(2).unwrap_or(&0) as u32;
        for k in 0..4 {
            if k <= c.len() {
                s.push(A[(n >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                s.push('=');
            }
        }
    }
    s
}

#[cfg(test)]
mod tests {
    #[test]
    fn base64_of_the_rfc_examples() {
        for (raw, enc) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(super::base64(raw.as_bytes()), enc);
        }
    }
}
