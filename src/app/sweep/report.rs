//! The sweep's figures and its self-contained `report.html`, from `results.csv`.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::plan::{Axis, Plan};
use super::results::{Groups, ResultsHeader};
use crate::Error;
use crate::report::output;
use crate::report::plot::BandPoint;

/// `plots/true_rms.png` (true-error RMS against the first numeric axis, a line per group of
/// categorical values), `plots/success.png` (success rate per group) and `report.html` (one
/// self-contained page: the plots embedded, the summary table, the plan, the facts of the run),
/// all from `results.csv`.
pub fn figures_and_report(dir: &Path, plan: &Plan, facts: &str) -> Result<(), Error> {
    // The results typed, for pandas and polars, beside the CSV.
    #[cfg(feature = "parquet")]
    super::parquet::write_results(dir)?;
    let text = std::fs::read_to_string(dir.join("results.csv"))
        .map_err(|e| Error::Runtime(format!("{}: {}", dir.join("results.csv").display(), crate::io_reason(&e))))?;
    let x_axis = plan.axes.iter().position(Axis::plottable);
    let Read { mut groups, points, misaligned } = read_results(plan, &text, x_axis)?;
    let plots = dir.join("plots");
    std::fs::create_dir_all(&plots)
        .map_err(|e| Error::Runtime(format!("{}: {}", plots.display(), crate::io_reason(&e))))?;
    let mut images = Vec::new();
    let mut rate_table = String::new();
    if let Some(ax) = x_axis {
        let key = &plan.axes[ax].key;
        let degrees = key.contains("psi");
        let mut series: BTreeMap<String, Vec<BandPoint>> = BTreeMap::new();
        let mut rates: BTreeMap<String, Vec<BandPoint>> = BTreeMap::new();
        let mut cells: BTreeMap<(u64, String), (u64, u64)> = BTreeMap::new();
        let mut xs: BTreeMap<u64, f64> = BTreeMap::new();
        for ((name, xi), (x, mut v, ok, n)) in points {
            let x = if degrees { x.to_degrees() } else { x };
            xs.insert(xi, x);
            cells.insert((xi, name.clone()), (ok, n));
            let (lo, hi) = wilson(ok, n);
            rates.entry(name.clone()).or_default().push(BandPoint { x, mid: ok as f64 / n.max(1) as f64, lo, hi });
            if v.is_empty() {
                continue;
            }
            v.sort_by(f64::total_cmp);
            let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
            series.entry(name).or_default().push(BandPoint { x, mid: q(0.5), lo: q(0.25), hi: q(0.75) });
        }
        let label = axis_label(key, degrees);
        let series: Vec<(String, Vec<BandPoint>)> = series.into_iter().collect();
        let path = plots.join("true_rms.png");
        crate::report::plot::sweep_lines(&series, &label, plan.success_px, &path)?;
        images.push(("True-error RMS against ".to_string() + key, path));
        let rates: Vec<(String, Vec<BandPoint>)> = rates.into_iter().collect();
        let path = plots.join("success_by_value.png");
        crate::report::plot::sweep_rates(&rates, &label, &path)?;
        images.push((format!("Success rate against {key}"), path));
        let names: Vec<String> = rates.iter().map(|(n, _)| n.clone()).collect();
        rate_table = success_table(key, &label, &names, &xs, &cells);
    }
    if !misaligned.is_empty() {
        let series: Vec<(String, Vec<(f64, f64)>)> = misaligned.into_iter().collect();
        let path = plots.join("true_rms_vs_misalignment.png");
        crate::report::plot::sweep_scatter(&series, plan.success_px, &path)?;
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
    crate::report::plot::sweep_bars(&rates, &path)?;
    images.push(("Success rate".to_string(), path));
    let summary = groups.csv();
    let provenance = super::info::SweepInfo::read(dir).ok();
    output::write_atomic(
        &dir.join("report.html"),
        report_html(plan, facts, provenance.as_ref(), &summary, &rate_table, &images)?.as_bytes(),
    )
}

/// What the figures are drawn from: the summary's groups, the runs per series and x value,
/// and each group's (misalignment, true-error RMS) of every run that has one.
struct Read {
    groups: Groups,
    points: BTreeMap<(String, u64), Point>,
    misaligned: BTreeMap<String, Vec<(f64, f64)>>,
}

/// `results.csv`'s `text` read into [`Read`], a series per group of categorical values, x the
/// axis `x_axis` (if any).
fn read_results(plan: &Plan, text: &str, x_axis: Option<usize>) -> Result<Read, Error> {
    let cats: Vec<usize> = (0..plan.axes.len()).filter(|&k| !plan.axes[k].numeric()).collect();
    let mut groups = Groups::new(plan);
    // (series, x) → (x, true-error RMS values, successes, runs).
    let mut points: BTreeMap<(String, u64), Point> = BTreeMap::new();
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
        // (A run that never measured the target has no true error to plot: its failure is in
        // the success rates.)
        if let (Some(t), Some(m)) = (row.true_rms(), row.outcome.and_then(|o| o.misalignment_deg)) {
            misaligned.entry(name.clone()).or_default().push((m, t));
        }
        let Some(ax) = x_axis else { continue };
        let x = plan.axes[ax].values[idx[ax]]
            .as_float()
            .or_else(|| plan.axes[ax].values[idx[ax]].as_integer().map(|i| i as f64))
            .unwrap_or(0.0);
        let p = points.entry((name, idx[ax] as u64)).or_insert((x, Vec::new(), 0, 0));
        p.1.extend(row.true_rms());
        p.2 += row.success(plan.success_px) as u64;
        p.3 += 1;
    }
    Ok(Read { groups, points, misaligned })
}

/// The success rates as a table: a row per value of the x axis `key`, a column per series.
fn success_table(
    key: &str,
    label: &str,
    names: &[String],
    xs: &BTreeMap<u64, f64>,
    cells: &BTreeMap<(u64, String), (u64, u64)>,
) -> String {
    let mut rate_table = String::new();
    // The same as a table: a row per axis value, a column per series.
    let _ =
        write!(rate_table, "<h2>Success by {} and group</h2>\n<table>\n<tr><th>{}</th>", escape(key), escape(label));
    for n in names {
        let _ = write!(rate_table, "<th>{}</th>", escape(n));
    }
    rate_table.push_str("</tr>\n");
    for (xi, x) in xs {
        let _ = write!(rate_table, "<tr><td>{}</td>", fmt_value(*x));
        for n in names {
            let (ok, runs) = cells.get(&(*xi, n.clone())).copied().unwrap_or((0, 0));
            let (lo, hi) = wilson(ok, runs);
            let _ = write!(
                rate_table,
                "<td title=\"90 % interval {:.0}–{:.0} %\">{ok}/{runs}</td>",
                100.0 * lo,
                100.0 * hi
            );
        }
        rate_table.push_str("</tr>\n");
    }
    rate_table.push_str(
        "</table>\n<p>Cells: runs that succeeded / runs (hover: the 90 % Wilson interval of the rate).</p>\n",
    );
    rate_table
}

/// One series' runs at one value of the x axis: x, their true-error RMS values, successes, runs.
type Point = (f64, Vec<f64>, u64, u64);

/// The 90 % Wilson score interval of a success rate k/n (z = 1.645), as fractions.
fn wilson(k: u64, n: u64) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let (z, n, p) = (1.645f64, n as f64, k as f64 / n as f64);
    let d = 1.0 + z * z / n;
    let c = (p + z * z / (2.0 * n)) / d;
    let h = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / d;
    ((c - h).max(0.0), (c + h).min(1.0))
}

/// An axis label with its unit: degrees for angles, s for times, px for image sizes and places.
fn axis_label(key: &str, degrees: bool) -> String {
    let last = key.rsplit('.').find(|p| p.parse::<usize>().is_err()).unwrap_or(key);
    let unit = match last {
        _ if degrees => "°",
        "t0" | "t1" | "duration" | "latency" | "exposure" | "sigma" | "ramp" | "tau" | "settle" | "memory"
        | "coast" | "coast_window" | "resume_after" => "s",
        "image_px" | "radius" | "window" | "measurement_px" | "offset" | "width" | "height" => "px",
        "omega" | "lambda_m" | "lambda_c" | "gain" => "1/s",
        "fps" => "1/s",
        "image_sigma" | "threshold" => "grey levels",
        "probe_speed" => "mm/s",
        _ => "",
    };
    if unit.is_empty() { key.to_string() } else { format!("{key} [{unit}]") }
}

/// A number as a table shows it: integers bare, else up to 4 significant decimals.
fn fmt_value(x: f64) -> String {
    if x.fract() == 0.0 && x.abs() < 1e9 {
        format!("{x:.0}")
    } else {
        format!("{x:.4}").trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

/// The plan in a few lines: each axis as a range (`from … to …, n values`) when it is evenly
/// spaced numbers, else its first values.
fn compact_plan(plan: &Plan) -> String {
    let mut out = format!(
        "scenario = {}\nmeasurement = {}\nduration = {}\nseeds = {} ({})\nsuccess_px = {}\n",
        plan.scenario,
        plan.measurement.as_str(),
        plan.duration.map_or("the scenario's".to_string(), |d| format!("{d} s")),
        plan.seeds.len(),
        short_list(&plan.seeds.iter().map(|s| s.to_string()).collect::<Vec<_>>()),
        plan.success_px
    );
    for (k, v) in &plan.set {
        let _ = writeln!(out, "set {k} = {}", shorten(&v.to_string()));
    }
    for a in &plan.axes {
        let nums: Option<Vec<f64>> =
            a.values.iter().map(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64))).collect();
        let even = nums.as_ref().filter(|n| n.len() > 2).is_some_and(|n| {
            let d = n[1] - n[0];
            n.windows(2).all(|w| ((w[1] - w[0]) - d).abs() <= 1e-9 * d.abs().max(1.0))
        });
        let shown = match (&nums, even) {
            (Some(n), true) => format!("from {} to {}, {} values", fmt_value(n[0]), fmt_value(n[n.len() - 1]), n.len()),
            _ => {
                let vals: Vec<String> = a.values.iter().map(|v| shorten(&v.to_string())).collect();
                format!("{} ({} values)", short_list(&vals), vals.len())
            }
        };
        let _ = writeln!(out, "axis {} = {shown}", a.key);
    }
    let _ = write!(out, "{} runs", plan.runs());
    out
}

/// At most 6 items, then `…`.
fn short_list(items: &[String]) -> String {
    if items.len() <= 6 {
        items.join(", ")
    } else {
        format!("{}, …, {}", items[..5].join(", "), items[items.len() - 1])
    }
}

/// A long value cut to 60 characters.
fn shorten(s: &str) -> String {
    if s.chars().count() <= 60 { s.to_string() } else { s.chars().take(57).collect::<String>() + "…" }
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}

/// The report page: nothing external (the PNGs inline as data URLs).
fn report_html(
    plan: &Plan,
    facts: &str,
    provenance: Option<&super::info::SweepInfo>,
    summary_csv: &str,
    rate_table: &str,
    images: &[(String, PathBuf)],
) -> Result<String, Error> {
    let mut h = String::from(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>smc-servo sweep</title>\n<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}table{border-collapse:collapse}td,th{border:1px solid #bbb;padding:4px 8px;text-align:right}th{background:#eee}td:first-child,th:first-child{text-align:left}pre{background:#f6f6f6;padding:1em;overflow-x:auto}img{max-width:100%}.warn{background:#fdd;border:1px solid #c00;padding:0.5em}</style></head><body>\n",
    );
    let _ = writeln!(h, "<h1>smc-servo sweep</h1>");
    if facts.starts_with("INTERRUPTED") {
        let _ = writeln!(h, "<p class=\"warn\">{}</p>", escape(facts));
    } else {
        let _ = writeln!(h, "<p>{}</p>", escape(facts));
    }
    if let Some(p) = provenance {
        let _ = writeln!(
            h,
            "<p>smc-servo {}{}, {}; started {}{}; <code>{}</code>; plan {}{}.</p>",
            escape(&p.version),
            p.commit.as_deref().map(|c| format!(" ({})", &c[..c.len().min(12)])).unwrap_or_default(),
            escape(&p.machine),
            escape(&p.started),
            p.ended.as_deref().map(|e| format!(", ended {e}")).unwrap_or_default(),
            escape(&p.command.join(" ")),
            escape(&p.plan_hash),
            p.shard.as_deref().map(|s| format!(", shard {s}")).unwrap_or_default(),
        );
    }
    let _ = writeln!(
        h,
        "<p>Success: the run ended normally and its true-error RMS over the last 10 s is below {} px.</p>",
        plan.success_px
    );
    h.push_str("<h2>Summary</h2>\n<table>\n");
    for (i, line) in summary_csv.lines().filter(|l| !l.starts_with('#')).enumerate() {
        let cells: Vec<String> = csv::ReaderBuilder::new()
            .has_headers(false)
            .from_reader(line.as_bytes())
            .records()
            .next()
            .and_then(|r| r.ok())
            .map(|r| r.iter().map(|c| escape(&shorten(c))).collect())
            .unwrap_or_default();
        let tag = if i == 0 { "th" } else { "td" };
        let _ = writeln!(h, "<tr>{}</tr>", cells.iter().map(|c| format!("<{tag}>{c}</{tag}>")).collect::<String>());
    }
    h.push_str("</table>\n");
    h.push_str(rate_table);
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
        "<h2>Plan</h2>\n<pre>{}</pre>\n<p>The plan in full: <code>plan.toml</code>; rows of every run: <code>results.csv</code>; groups: <code>summary.csv</code>; provenance: <code>sweep.json</code>.</p>\n</body></html>",
        escape(&compact_plan(plan))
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
    use super::*;

    #[test]
    fn wilson_intervals_and_units() {
        let (lo, hi) = wilson(4, 4);
        assert!((lo - 0.597).abs() < 0.005 && hi == 1.0, "{lo} {hi}");
        let (lo, hi) = wilson(50, 100);
        assert!((lo - 0.419).abs() < 0.005 && (hi - 0.581).abs() < 0.005, "{lo} {hi}");
        assert_eq!(wilson(0, 0), (0.0, 1.0));
        assert_eq!(axis_label("camera.psi.initial", true), "camera.psi.initial [°]");
        assert_eq!(axis_label("faults.0.image_px.1", false), "faults.0.image_px.1 [px]");
        assert_eq!(axis_label("faults.0.t1", false), "faults.0.t1 [s]");
        assert_eq!(fmt_value(-120.0), "-120");
        assert_eq!(fmt_value(0.25), "0.25");
    }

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
