//! The recording formats shared by `sim-server run` and `sim-monitor` (text only; callers do the
//! file IO):
//!
//! - states: `step,t,body,qx,qy,qz,px,py,pz`, `body` being `target` or the agent index from 0;
//! - metrics: `step,t,` then [`Metrics::COLUMNS`].
//!
//! Every f64 is printed with Rust's shortest round-trip formatting, so it parses back to the same
//! bits.

use crate::diagnostics::Metrics;
use crate::geometry::Vec3;
use crate::state::{Body, State};
use std::fmt::Write as _;
use thiserror::Error;

/// The header line.
pub const STATES_HEADER: &str = "step,t,body,qx,qy,qz,px,py,pz";

/// A states CSV that cannot be read.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum StatesCsvError {
    /// The first line is not [`STATES_HEADER`].
    #[error("line 1: expected the header `{STATES_HEADER}`")]
    Header,
    /// A row that does not parse.
    #[error("line {line}: {reason}")]
    Row {
        /// The 1-based line number.
        line: usize,
        /// What is wrong with it.
        reason: String,
    },
    /// The requested step is not in the file.
    #[error("step {step} is not in the file")]
    MissingStep {
        /// The step asked for.
        step: u64,
    },
    /// The step's rows do not describe one target and agents 0..N-1.
    #[error("step {step}: {reason}")]
    Incomplete {
        /// The step.
        step: u64,
        /// What is missing.
        reason: String,
    },
}

/// Writes `x` so that it parses back to the same bits: plain decimals for ordinary magnitudes,
/// exponent notation for very small or large ones (Rust's shortest round-trip digits either way).
pub struct Exact(pub f64);

impl std::fmt::Display for Exact {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let a = self.0.abs();
        if a == 0.0 || !a.is_finite() || (1e-5..1e16).contains(&a) {
            write!(f, "{}", self.0)
        } else {
            write!(f, "{:e}", self.0)
        }
    }
}

/// The header line of the metrics CSV.
pub fn metrics_header() -> String {
    let mut h = String::from("step,t");
    for c in Metrics::COLUMNS {
        h.push(',');
        h.push_str(c);
    }
    h
}

/// Appends one metrics row.
pub fn write_metrics_row(out: &mut String, step: u64, t: f64, m: &Metrics) {
    let _ = write!(out, "{step},{}", Exact(t));
    for v in m.values() {
        let _ = write!(out, ",{}", Exact(v));
    }
    out.push('\n');
}

/// Appends the rows of one step (target first, then agents in index order) to `out`.
pub fn write_state_rows(out: &mut String, step: u64, t: f64, state: &State) {
    let mut row = |body: &dyn std::fmt::Display, q: &Vec3, p: &Vec3| {
        let e = Exact;
        let _ =
            writeln!(out, "{step},{},{body},{},{},{},{},{},{}", e(t), e(q.x), e(q.y), e(q.z), e(p.x), e(p.y), e(p.z));
    };
    row(&"target", &state.target.q, &state.target.p);
    for (i, (q, p)) in state.q.iter().zip(state.p.iter()).enumerate() {
        row(&i, &q, &p);
    }
}

/// The bodies recorded at one step.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedStep {
    /// The step counter of the rows.
    pub step: u64,
    /// The target.
    pub target: Body,
    /// The agents in index order.
    pub agents: Vec<Body>,
}

/// Reads the rows of `step` (or of the first step in the file when `None`).
pub fn read_step(text: &str, step: Option<u64>) -> Result<RecordedStep, StatesCsvError> {
    let mut lines = text.lines().enumerate();
    match lines.next() {
        Some((_, h)) if h.trim() == STATES_HEADER => {}
        _ => return Err(StatesCsvError::Header),
    }
    let mut chosen: Option<u64> = step;
    let mut target: Option<Body> = None;
    let mut agents: Vec<Option<Body>> = Vec::new();
    for (idx, line) in lines {
        let line_no = idx + 1;
        if line.trim().is_empty() {
            continue;
        }
        let bad = |reason: String| StatesCsvError::Row { line: line_no, reason };
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        if fields.len() != 9 {
            return Err(bad(format!("expected 9 fields, found {}", fields.len())));
        }
        let row_step: u64 = fields[0].parse().map_err(|_| bad(format!("step `{}` is not an integer", fields[0])))?;
        let want = *chosen.get_or_insert(row_step);
        if row_step != want {
            if row_step > want && (target.is_some() || !agents.is_empty()) {
                break;
            }
            continue;
        }
        let mut x = [0.0; 6];
        for (k, v) in x.iter_mut().enumerate() {
            let s = fields[3 + k];
            *v = s.parse().map_err(|_| bad(format!("`{s}` is not a number")))?;
        }
        let body = Body { q: Vec3::new(x[0], x[1], x[2]), p: Vec3::new(x[3], x[4], x[5]) };
        if fields[2] == "target" {
            if target.replace(body).is_some() {
                return Err(bad("a second target row for this step".into()));
            }
        } else {
            let i: usize = fields[2]
                .parse()
                .map_err(|_| bad(format!("body `{}` is neither `target` nor an agent index", fields[2])))?;
            if agents.len() <= i {
                agents.resize(i + 1, None);
            }
            if agents[i].replace(body).is_some() {
                return Err(bad(format!("a second row for agent {i} at this step")));
            }
        }
    }
    let step = match chosen {
        Some(s) => s,
        None => return Err(StatesCsvError::Incomplete { step: 0, reason: "the file has no rows".into() }),
    };
    let incomplete = |reason: String| StatesCsvError::Incomplete { step, reason };
    if target.is_none() && agents.is_empty() {
        return Err(StatesCsvError::MissingStep { step });
    }
    let target = target.ok_or_else(|| incomplete("no `target` row".into()))?;
    let agents = agents
        .into_iter()
        .enumerate()
        .map(|(i, b)| b.ok_or_else(|| incomplete(format!("no row for agent {i}"))))
        .collect::<Result<Vec<_>, _>>()?;
    if agents.is_empty() {
        return Err(incomplete("no agent rows".into()));
    }
    Ok(RecordedStep { step, target, agents })
}
