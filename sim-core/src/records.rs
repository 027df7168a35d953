//! The recording formats shared by `sim-server run` and `sim-monitor` (text only; callers do the
//! file IO):
//!
//! - states: `step,t,body,qx,qy,qz,px,py,pz`, `body` being `target` or the agent index from 0;
//! - metrics: `step,t,` then [`Metrics::COLUMNS`].
//!
//! Every f64 is printed with Rust's shortest round-trip formatting, so it parses back to the same
//! bits.

use crate::diagnostics::Metrics;
use crate::state::{Body, State};
use crate::Vec3;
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

/// The bodies recorded at one step of a states CSV: what [`read_step`] reads, and the initial
/// data from elsewhere that [`Scenario::parse`](crate::Scenario::parse) takes in place of a
/// scenario's own (the run resumes at `step`).
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedStep {
    /// The step counter of the rows; a run started from them resumes there.
    pub step: u64,
    /// The target.
    pub target: Body,
    /// The agents in index order.
    pub agents: Vec<Body>,
}

/// Reads the rows of `step` (or of the first step in the file when `None`). Every row up to the
/// step's end is checked (9 fields, an integer step, a finite t shared by the step's rows); the
/// step's rows must be the target, then agents 0..N-1 in order, as [`write_state_rows`] writes
/// them, and N must be the file's first step's (a shorter step is a cut file).
pub fn read_step(text: &str, step: Option<u64>) -> Result<RecordedStep, StatesCsvError> {
    let mut lines = text.lines().enumerate();
    match lines.next() {
        Some((_, h)) if h.trim() == STATES_HEADER => {}
        _ => return Err(StatesCsvError::Header),
    }
    let mut chosen: Option<u64> = step;
    let mut target: Option<Body> = None;
    let mut agents: Vec<Body> = Vec::new();
    // The file's first step and how many agent rows it has, to compare the chosen step with.
    let mut first: Option<(u64, usize)> = None;
    // The t of the step being read (every row of one step has the same t).
    let mut step_t: Option<(u64, f64)> = None;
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
        let t: f64 = match fields[1].parse::<f64>() {
            Ok(t) if t.is_finite() => t,
            _ => return Err(bad(format!("t `{}` is not a finite number", fields[1]))),
        };
        match step_t {
            Some((s, t0)) if s == row_step && t.to_bits() != t0.to_bits() => {
                return Err(bad(format!("t = {t} differs from t = {t0} of the step's earlier rows")));
            }
            Some((s, _)) if s == row_step => {}
            _ => step_t = Some((row_step, t)),
        }
        let agent_row = fields[2] != "target";
        match &mut first {
            None => first = Some((row_step, usize::from(agent_row))),
            Some((s, count)) if *s == row_step => *count += usize::from(agent_row),
            Some(_) => {}
        }
        let want = *chosen.get_or_insert(row_step);
        if row_step != want {
            if row_step > want && target.is_some() {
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
        let expected = || match target {
            None => "`target`".to_string(),
            Some(_) => format!("agent {}", agents.len()),
        };
        let in_order = match (target.is_some(), fields[2]) {
            (false, "target") => true,
            (true, body) => body.parse::<usize>().is_ok_and(|i| i == agents.len()),
            (false, _) => false,
        };
        if !in_order {
            return Err(bad(format!(
                "body `{}` where the row of {} belongs (a step's rows are the target, then agents 0..N-1 in order)",
                fields[2],
                expected()
            )));
        }
        if agent_row {
            agents.push(body);
        } else {
            target = Some(body);
        }
    }
    let step = match chosen {
        Some(s) => s,
        None => return Err(StatesCsvError::Incomplete { step: 0, reason: "the file has no rows".into() }),
    };
    let incomplete = |reason: String| StatesCsvError::Incomplete { step, reason };
    let target = target.ok_or(StatesCsvError::MissingStep { step })?;
    if agents.is_empty() {
        return Err(incomplete("no agent rows".into()));
    }
    match first {
        Some((first_step, n)) if first_step != step && n != agents.len() => {
            return Err(incomplete(format!(
                "{} agent rows, but the file's first step {first_step} has {n}: the file is cut or mixes runs",
                agents.len()
            )));
        }
        _ => {}
    }
    Ok(RecordedStep { step, target, agents })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fuzz;
    use proptest::prelude::*;

    /// Steps 0 and 10 of a target and `n` agents, as `write_state_rows` writes them.
    fn two_steps(n: usize) -> String {
        let mut s = format!("{STATES_HEADER}\n");
        for (step, t) in [(0u64, 0.0), (10, 0.1)] {
            s.push_str(&format!("{step},{t},target,1,0,0,0,0.5,0\n"));
            for i in 0..n {
                s.push_str(&format!("{step},{t},{i},0,1,0,0.25,0,{i}\n"));
            }
        }
        s
    }

    #[test]
    fn a_complete_step_is_read_at_any_step() {
        let text = two_steps(3);
        let first = read_step(&text, None).unwrap();
        assert_eq!((first.step, first.agents.len()), (0, 3));
        let last = read_step(&text, Some(10)).unwrap();
        assert_eq!((last.step, last.agents.len()), (10, 3));
        assert_eq!(last.agents[2].p, Vec3::new(0.25, 0.0, 2.0));
        assert_eq!(read_step(&text, Some(5)), Err(StatesCsvError::MissingStep { step: 5 }));
    }

    #[test]
    fn a_step_with_fewer_rows_than_the_first_is_refused_naming_both_counts() {
        // A file cut in the middle of its last step.
        let text = two_steps(6);
        let cut: String = text.lines().take(1 + 7 + 4).map(|l| format!("{l}\n")).collect();
        let e = read_step(&cut, Some(10)).unwrap_err().to_string();
        assert!(e.contains("step 10") && e.contains("3 agent rows") && e.contains("first step 0 has 6"), "{e}");
    }

    #[test]
    fn garbage_in_the_t_column_is_refused_with_its_line() {
        for bad in ["x", "nan", "1e400", ""] {
            let text = two_steps(2).replacen("10,0.1,0,", &format!("10,{bad},0,"), 1);
            let e = read_step(&text, Some(10)).unwrap_err().to_string();
            assert!(e.starts_with("line 6: t ") && e.contains("not a finite number"), "{bad}: {e}");
        }
        // The rows of one step share their t.
        let text = two_steps(2).replacen("10,0.1,1,", "10,0.2,1,", 1);
        let e = read_step(&text, Some(10)).unwrap_err().to_string();
        assert!(e.starts_with("line 7:") && e.contains("differs"), "{e}");
    }

    #[test]
    fn rows_out_of_order_duplicated_or_missing_are_refused() {
        let file = |bodies: &[&str]| {
            let rows: String = bodies.iter().map(|b| format!("0,0,{b},1,0,0,0,0,0\n")).collect();
            format!("{STATES_HEADER}\n{rows}")
        };
        assert!(read_step(&file(&["target", "0", "1"]), None).is_ok());
        let e = |bodies: &[&str]| read_step(&file(bodies), None).unwrap_err().to_string();
        assert!(e(&["target", "1", "0"]).contains("line 3: body `1` where the row of agent 0 belongs"));
        assert!(e(&["target", "0", "0"]).contains("line 4: body `0` where the row of agent 1 belongs"));
        assert!(e(&["0", "1"]).contains("line 2: body `0` where the row of `target` belongs"));
        assert!(e(&["target", "0", "target"]).contains("line 4"));
        assert!(e(&["target", "0", "x"]).contains("body `x`"));
        assert!(e(&["target"]).contains("no agent rows"));
    }

    /// A states file of random width and length, or random lines.
    fn states_text() -> impl Strategy<Value = String> {
        let valid = (1..5usize).prop_map(two_steps);
        let mutated = (valid, prop::collection::vec(fuzz::mutation(), 0..6)).prop_map(|(t, m)| fuzz::apply(&t, &m));
        let lines = prop::collection::vec("[0-9a-z,.eE+-]{0,40}", 0..12)
            .prop_map(|l| format!("{STATES_HEADER}\n{}", l.join("\n")));
        prop_oneof![4 => mutated, 1 => lines, 1 => any::<String>()]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

        #[test]
        fn any_states_text_is_a_complete_step_or_a_typed_refusal(text in states_text(), step in prop::option::of(0..12u64)) {
            match read_step(&text, step) {
                Ok(rec) => {
                    prop_assert!(!rec.agents.is_empty());
                    if let Some(s) = step {
                        prop_assert_eq!(rec.step, s);
                    }
                }
                Err(e) => prop_assert!(!e.to_string().is_empty()),
            }
        }
    }
}
