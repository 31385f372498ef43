//! `log.csv`: one row per sample, written as the loop runs and read back by `plot`. One row
//! type ([`LogRow`]) for every plant; its columns depend on the plant's kind ([`LogKind`]):
//!
//! - the visual servo: [`LOG_HEADER`] (y and u in px and mm/s, θ, ψ, tracker status, the true
//!   centroid, ρ, the saturated and damped flags);
//! - a normal-form plant of dimension l:
//!   `t,frame,y1..yl,ym1..yl,e1..el,e_norm,phi_m,q,k,u1..ul,rho,eta_norm,eta_bar`.
//!
//! Rows are flushed one whole line at a time, so the file is valid up to its last line even if
//! the process dies; a reader stops at a partial or malformed last row and says where.

use std::path::Path;

use super::LineFile;
use crate::Error;
use crate::sim::{FrameRecord, Observer, TrackStatus};
use smc_control::plant::JointRates;

/// The columns of a visual-servo log, in order.
pub const LOG_HEADER: &[&str] = &[
    "t",
    "frame",
    "y1",
    "y2",
    "ym1",
    "ym2",
    "e1",
    "e2",
    "e_norm",
    "phi_m",
    "q",
    "k",
    "u1",
    "u2",
    "theta1",
    "theta2",
    "psi",
    "track_status",
    "cx_true",
    "cy_true",
    "rho",
    "saturated",
    "damped",
];

/// The columns an arm with a servo or joint limits adds after [`LOG_HEADER`]: the joint rates
/// it is asked for (J⁻¹u after the speed limit, u this sample's command), those it has, and
/// whether a joint stands at a limit.
pub const JOINT_COLUMNS: &[&str] = &["qdot_cmd1", "qdot_cmd2", "qdot1", "qdot2", "at_limit"];

/// Which columns a log has.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogKind {
    /// The visual servo ([`LOG_HEADER`]).
    VisualServo,
    /// The visual servo with a servo or joint limits: [`LOG_HEADER`] then [`JOINT_COLUMNS`].
    VisualServoJoints,
    /// A normal-form plant with l outputs.
    Plant(usize),
}

impl LogKind {
    /// The header's column names.
    pub fn columns(&self) -> Vec<String> {
        match *self {
            LogKind::VisualServo => LOG_HEADER.iter().map(|s| s.to_string()).collect(),
            LogKind::VisualServoJoints => LOG_HEADER.iter().chain(JOINT_COLUMNS).map(|s| s.to_string()).collect(),
            LogKind::Plant(l) => {
                let mut cols = vec!["t".to_string(), "frame".to_string()];
                for p in ["y", "ym", "e"] {
                    cols.extend((1..=l).map(|i| format!("{p}{i}")));
                }
                cols.extend(["e_norm", "phi_m", "q", "k"].map(String::from));
                cols.extend((1..=l).map(|i| format!("u{i}")));
                cols.extend(["rho", "eta_norm", "eta_bar"].map(String::from));
                cols
            }
        }
    }

    /// Output dimension l.
    pub fn dim(&self) -> usize {
        match *self {
            LogKind::VisualServo | LogKind::VisualServoJoints => 2,
            LogKind::Plant(l) => l,
        }
    }

    /// A visual servo's log (with or without the joint columns).
    pub fn is_visual_servo(&self) -> bool {
        matches!(self, LogKind::VisualServo | LogKind::VisualServoJoints)
    }
}

/// The columns only one kind of log has.
#[derive(Debug, Clone, PartialEq)]
pub enum RowExtra {
    /// Visual servo (an external rig's too: NaN, an empty cell, where it does not know θ, ψ or
    /// the true centroid).
    VisualServo {
        /// θ, rad.
        theta: [f64; 2],
        /// ψ, rad.
        psi: f64,
        /// How the frame was tracked.
        status: TrackStatus,
        /// The analytic centroid K_p x + y₀, px.
        true_px: [f64; 2],
        /// The joint-speed limit was hit.
        saturated: bool,
        /// Damped least squares was used.
        damped: bool,
        /// An arm with a servo or joint limits: its joint rates ([`JOINT_COLUMNS`]).
        joints: Option<JointRates>,
    },
    /// Normal-form plant.
    Plant {
        /// |η| of the unmeasured state.
        eta_norm: f64,
        /// The norm observer's η̄ (5).
        eta_bar: f64,
    },
}

/// One row of `log.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct LogRow {
    /// Time, s.
    pub t: f64,
    /// Frame index.
    pub frame: u64,
    /// The measured output (None when lost).
    pub y: Option<Vec<f64>>,
    /// y_m.
    pub ym: Vec<f64>,
    /// e = y − y_m.
    pub e: Vec<f64>,
    /// |e|.
    pub e_norm: f64,
    /// φ_m (None, an empty column, for a controller without a monitoring function).
    pub phi_m: Option<f64>,
    /// Pre-compensator index.
    pub q: usize,
    /// Switches so far.
    pub k: usize,
    /// The control u.
    pub u: Vec<f64>,
    /// The modulation ρ.
    pub rho: f64,
    /// The kind's own columns.
    pub extra: RowExtra,
}

impl LogRow {
    /// The row of one sample of the loop.
    pub fn from_record(r: &FrameRecord) -> Self {
        let c = &r.control;
        let s = &r.sample;
        let extra = match &s.truth.camera {
            Some(view) => RowExtra::VisualServo {
                theta: [view.theta[0], view.theta[1]],
                psi: view.psi,
                status: r.measurement.status,
                true_px: [s.truth.y[0], s.truth.y[1]],
                saturated: r.flags.saturated,
                damped: r.flags.damped,
                joints: r.joints,
            },
            None => RowExtra::Plant { eta_norm: s.truth.eta_norm, eta_bar: c.eta_bar },
        };
        LogRow {
            t: s.t,
            frame: s.frame,
            y: r.measurement.y.as_ref().map(|y| y.iter().copied().collect()),
            ym: c.ym.iter().copied().collect(),
            e: c.e.iter().copied().collect(),
            e_norm: c.e_norm,
            phi_m: c.phi_m,
            q: c.q,
            k: c.k,
            u: c.u.iter().copied().collect(),
            rho: c.rho,
            extra,
        }
    }

    /// Its kind of log.
    pub fn kind(&self) -> LogKind {
        match self.extra {
            RowExtra::VisualServo { joints: None, .. } => LogKind::VisualServo,
            RowExtra::VisualServo { joints: Some(_), .. } => LogKind::VisualServoJoints,
            RowExtra::Plant { .. } => LogKind::Plant(self.ym.len()),
        }
    }

    /// Append the CSV line (without the newline). The visual servo keeps its documented
    /// precision (px to 4 decimals, u, θ, ψ to 6); plant logs use 6 throughout.
    pub fn write_csv(&self, l: &mut String) {
        use std::fmt::Write as _;
        let n = self.ym.len();
        let _ = write!(l, "{:.6},{}", self.t, self.frame);
        let vs = matches!(self.extra, RowExtra::VisualServo { .. });
        let p = if vs { 4 } else { 6 };
        match &self.y {
            Some(y) => y.iter().for_each(|v| {
                let _ = write!(l, ",{v:.p$}");
            }),
            None => (0..n).for_each(|_| l.push(',')),
        }
        for v in self.ym.iter().chain(&self.e).chain([&self.e_norm]) {
            let _ = write!(l, ",{v:.p$}");
        }
        match self.phi_m {
            Some(v) => {
                let _ = write!(l, ",{v:.p$}");
            }
            None => l.push(','),
        }
        let _ = write!(l, ",{},{}", self.q, self.k);
        for v in &self.u {
            let _ = write!(l, ",{v:.6}");
        }
        match &self.extra {
            RowExtra::VisualServo { theta, psi, status, true_px, saturated, damped, joints } => {
                // θ, ψ and the true centroid are NaN where an external rig does not know them:
                // empty cells (a simulated run always knows them).
                let known = |l: &mut String, v: f64, p: usize| match v.is_finite() {
                    true => {
                        let _ = write!(l, ",{v:.p$}");
                    }
                    false => l.push(','),
                };
                known(l, theta[0], 6);
                known(l, theta[1], 6);
                known(l, *psi, 6);
                let _ = write!(l, ",{}", status.as_str());
                known(l, true_px[0], 4);
                known(l, true_px[1], 4);
                let _ = write!(l, ",{:.4},{},{}", self.rho, *saturated as u8, *damped as u8);
                if let Some(j) = joints {
                    let _ = write!(
                        l,
                        ",{:.6},{:.6},{:.6},{:.6},{}",
                        j.cmd[0], j.cmd[1], j.actual[0], j.actual[1], j.at_limit as u8
                    );
                }
            }
            RowExtra::Plant { eta_norm, eta_bar } => {
                let _ = write!(l, ",{:.6},{eta_norm:.6},{eta_bar:.6}", self.rho);
            }
        }
    }
}

/// Streams `log.csv`, one flushed line per sample. The header is written with the first row
/// (its columns follow the first row's kind), so a run that fails before its first sample
/// leaves an empty file rather than a wrong header.
pub struct LogWriter {
    file: LineFile,
    kind: Option<LogKind>,
    line: String,
}

impl LogWriter {
    /// Create the file.
    pub fn create(path: &Path) -> Result<Self, Error> {
        Ok(LogWriter { file: LineFile::create(path)?, kind: None, line: String::new() })
    }

    /// Write one row (and the header before the first).
    pub fn row(&mut self, row: &LogRow) -> Result<(), Error> {
        let kind = row.kind();
        match self.kind {
            None => {
                self.file.line(&kind.columns().join(","))?;
                self.kind = Some(kind);
            }
            Some(k) if k != kind => {
                return Err(Error::Runtime(format!("{}: a {kind:?} row in a {k:?} log", self.file.path().display())));
            }
            Some(_) => {}
        }
        self.line.clear();
        row.write_csv(&mut self.line);
        self.file.line(&self.line)
    }
}

impl Observer for LogWriter {
    fn frame(&mut self, rec: &FrameRecord) -> Result<(), smc_control::Error> {
        Ok(self.row(&LogRow::from_record(rec))?)
    }
}

/// What [`read`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct ReadReport {
    /// The log's kind (from its header).
    pub kind: LogKind,
    /// Rows read.
    pub rows: u64,
    /// Some(line) when the file ended in a partial or malformed row (an interrupted run): the
    /// rows before it were read.
    pub truncated_at: Option<usize>,
}

/// Read `log.csv` row by row, handing each to `each` (so a long log is never held whole). A
/// missing file or a bad header is an input error; a bad row stops the read there.
pub fn read(path: &Path, mut each: impl FnMut(LogRow)) -> Result<ReadReport, Error> {
    let show = path.display();
    let mut rdr = csv::ReaderBuilder::new()
        .flexible(true)
        .from_path(path)
        .map_err(|e| Error::input(format!("{show}: {}", csv_reason(&e))))?;
    let headers = rdr.headers().map_err(|e| Error::input(format!("{show}: {}", csv_reason(&e))))?.clone();
    let find = |name: &str| headers.iter().position(|h| h == name);
    let l = (1..).take_while(|i| find(&format!("y{i}")).is_some()).count();
    if l == 0 {
        return Err(Error::input(format!("{show}: no column `y1`")));
    }
    let kind = match (find("psi"), find("qdot1")) {
        (Some(_), Some(_)) => LogKind::VisualServoJoints,
        (Some(_), None) => LogKind::VisualServo,
        _ => LogKind::Plant(l),
    };
    // The kind's columns lead, in order; columns a later version adds after them are skipped.
    let want = kind.columns();
    if let Some((i, c)) = want.iter().enumerate().find(|(i, c)| headers.get(*i) != Some(c.as_str())) {
        return Err(Error::input(match find(c) {
            None => format!("{show}: no column `{c}`"),
            Some(at) => format!("{show}: column `{c}` is column {} (expected {})", at + 1, i + 1),
        }));
    }
    let width = headers.len();
    let mut report = ReadReport { kind, rows: 0, truncated_at: None };
    for (i, rec) in rdr.records().enumerate() {
        match rec.ok().filter(|r| r.len() == width).and_then(|r| parse_row(&r, kind)) {
            Some(row) => {
                each(row);
                report.rows += 1;
            }
            None => {
                report.truncated_at = Some(i + 2); // file line: the header is line 1
                break;
            }
        }
    }
    Ok(report)
}

fn parse_row(r: &csv::StringRecord, kind: LogKind) -> Option<LogRow> {
    let l = kind.dim();
    let num = |i: usize| r.get(i)?.parse::<f64>().ok().filter(|v| v.is_finite());
    let nums = |from: usize| (from..from + l).map(num).collect::<Option<Vec<f64>>>();
    let int = |i: usize| r.get(i)?.parse::<u64>().ok();
    // An empty y is a lost frame; anything else unreadable is a bad row.
    let y = if (2..2 + l).all(|i| r.get(i) == Some("")) { None } else { Some(nums(2)?) };
    let b = 2 + 3 * l; // e_norm
    let c = b + 4 + l; // after u
    let extra = match kind {
        LogKind::VisualServo | LogKind::VisualServoJoints => {
            let flag = |i: usize| match r.get(i)? {
                "0" => Some(false),
                "1" => Some(true),
                _ => None,
            };
            let j = c + 9;
            let joints = match kind {
                LogKind::VisualServoJoints => Some(JointRates {
                    cmd: [num(j)?, num(j + 1)?],
                    actual: [num(j + 2)?, num(j + 3)?],
                    at_limit: flag(j + 4)?,
                }),
                _ => None,
            };
            // An empty θ, ψ or true centroid: what an external rig did not know (NaN).
            let known = |i: usize| if r.get(i) == Some("") { Some(f64::NAN) } else { num(i) };
            RowExtra::VisualServo {
                theta: [known(c)?, known(c + 1)?],
                psi: known(c + 2)?,
                status: r.get(c + 3)?.parse().ok()?,
                true_px: [known(c + 4)?, known(c + 5)?],
                saturated: flag(c + 7)?,
                damped: flag(c + 8)?,
                joints,
            }
        }
        LogKind::Plant(_) => RowExtra::Plant { eta_norm: num(c + 1)?, eta_bar: num(c + 2)? },
    };
    let rho = match kind {
        LogKind::VisualServo | LogKind::VisualServoJoints => num(c + 6)?,
        LogKind::Plant(_) => num(c)?,
    };
    Some(LogRow {
        t: num(0)?,
        frame: int(1)?,
        y,
        ym: nums(2 + l)?,
        e: nums(2 + 2 * l)?,
        e_norm: num(b)?,
        phi_m: if r.get(b + 1) == Some("") { None } else { Some(num(b + 1)?) },
        q: int(b + 2)? as usize,
        k: int(b + 3)? as usize,
        u: nums(b + 4)?,
        rho,
        extra,
    })
}

fn csv_reason(e: &csv::Error) -> String {
    match e.kind() {
        csv::ErrorKind::Io(io) => crate::io_reason(io),
        _ => e.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows() -> Vec<LogRow> {
        let base = LogRow {
            t: 0.033333,
            frame: 1,
            y: Some(vec![330.1234, 275.5]),
            ym: vec![330.0, 275.25],
            e: vec![0.1234, 0.25],
            e_norm: 0.2788,
            phi_m: Some(15.9),
            q: 3,
            k: 2,
            u: vec![-1.5, 2.25],
            rho: 5.5,
            extra: RowExtra::VisualServo {
                theta: [0.6, 2.2],
                psi: 2.5,
                status: TrackStatus::Ok,
                true_px: [330.0625, 275.4375],
                saturated: false,
                damped: true,
                joints: None,
            },
        };
        let lost = LogRow { y: None, frame: 2, t: 0.066667, ..base.clone() };
        vec![base, lost]
    }

    /// The rows of an arm with a servo: the joint columns after the visual servo's.
    fn joint_rows() -> Vec<LogRow> {
        rows()
            .into_iter()
            .enumerate()
            .map(|(i, mut r)| {
                if let RowExtra::VisualServo { joints, .. } = &mut r.extra {
                    *joints = Some(JointRates { cmd: [0.5, -0.25], actual: [0.125, -0.0625], at_limit: i == 1 });
                }
                r
            })
            .collect()
    }

    /// What the writer writes, the reader reads back (at the written precision).
    #[test]
    fn rows_round_trip_through_the_file() {
        let dir = tempfile::tempdir().unwrap();
        for (kind, rows) in [
            (LogKind::VisualServo, rows()),
            (LogKind::VisualServoJoints, joint_rows()),
            (
                LogKind::Plant(1),
                vec![LogRow {
                    t: 0.5,
                    frame: 500,
                    y: Some(vec![0.25]),
                    ym: vec![0.125],
                    e: vec![0.125],
                    e_norm: 0.125,
                    phi_m: None,
                    q: 1,
                    k: 1,
                    u: vec![-0.75],
                    rho: 1.5,
                    extra: RowExtra::Plant { eta_norm: 0.375, eta_bar: 0.625 },
                }],
            ),
        ] {
            let path = dir.path().join(format!("{kind:?}.csv"));
            let mut w = LogWriter::create(&path).unwrap();
            rows.iter().for_each(|r| w.row(r).unwrap());
            drop(w);
            let text = std::fs::read_to_string(&path).unwrap();
            assert_eq!(text.lines().next().unwrap(), kind.columns().join(","));
            let mut back = Vec::new();
            let rep = read(&path, |r| back.push(r)).unwrap();
            assert_eq!((rep.kind, rep.rows, rep.truncated_at), (kind, rows.len() as u64, None));
            assert_eq!(back, rows);
        }
    }

    /// An external rig's row: θ, ψ and the true centroid it does not know are empty cells and
    /// read back as NaN; everything else as any row.
    #[test]
    fn a_rigs_unknowns_are_empty_cells() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("log.csv");
        let mut row = rows().remove(0);
        if let RowExtra::VisualServo { theta, psi, true_px, .. } = &mut row.extra {
            (*theta, *psi, *true_px) = ([0.5, f64::NAN], f64::NAN, [f64::NAN, f64::NAN]);
        }
        let mut w = LogWriter::create(&path).unwrap();
        w.row(&row).unwrap();
        drop(w);
        let text = std::fs::read_to_string(&path).unwrap();
        let line = text.lines().nth(1).unwrap();
        assert!(line.contains(",0.500000,,,ok,,,") && !line.contains("NaN"), "{line}");
        let mut back = Vec::new();
        read(&path, |r| back.push(r)).unwrap();
        let RowExtra::VisualServo { theta, psi, true_px, .. } = back[0].extra else { panic!("{:?}", back[0]) };
        assert!(theta[0] == 0.5 && theta[1].is_nan() && psi.is_nan() && true_px.iter().all(|v| v.is_nan()));
        assert_eq!((back[0].y.clone(), back[0].u.clone()), (row.y, row.u));
    }

    #[test]
    fn a_cut_row_stops_the_read() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("log.csv");
        let mut w = LogWriter::create(&path).unwrap();
        rows().iter().for_each(|r| w.row(r).unwrap());
        drop(w);
        let text = std::fs::read_to_string(&path).unwrap();
        std::fs::write(&path, &text[..text.len() - 9]).unwrap();
        let rep = read(&path, |_| ()).unwrap();
        assert_eq!((rep.rows, rep.truncated_at), (1, Some(3)));
    }
}
