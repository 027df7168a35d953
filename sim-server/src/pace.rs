//! How fast the server steps.

use anyhow::{bail, Result};

/// The pace of a served run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pace {
    /// As fast as possible.
    Fast,
    /// Absolute deadlines at this many times wall-clock speed.
    Realtime(f64),
    /// Step k runs once every lockstep participant sent its command (or "done") for step k.
    Lockstep,
}

impl Pace {
    /// Parses `fast`, `realtime`, `realtime:F` or `lockstep`.
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "fast" => Ok(Pace::Fast),
            "lockstep" => Ok(Pace::Lockstep),
            "realtime" => Ok(Pace::Realtime(1.0)),
            _ => match s.strip_prefix("realtime:").map(str::parse::<f64>) {
                Some(Ok(f)) if f.is_finite() && f > 0.0 => Ok(Pace::Realtime(f)),
                Some(_) => bail!("pace `{s}`: the factor F of realtime:F must be a number > 0"),
                None => bail!("pace `{s}`: use fast, realtime, realtime:F or lockstep"),
            },
        }
    }

    /// The wire code and factor.
    pub fn wire(self) -> (sim_protocol::PaceKind, f64) {
        match self {
            Pace::Fast => (sim_protocol::PaceKind::Fast, 1.0),
            Pace::Realtime(f) => (sim_protocol::PaceKind::Realtime, f),
            Pace::Lockstep => (sim_protocol::PaceKind::Lockstep, 1.0),
        }
    }
}

impl std::fmt::Display for Pace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Pace::Fast => f.write_str("fast"),
            Pace::Realtime(x) => write!(f, "realtime:{x}"),
            Pace::Lockstep => f.write_str("lockstep"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_every_pace_and_names_the_fix_otherwise() {
        assert_eq!(Pace::parse("fast").unwrap(), Pace::Fast);
        assert_eq!(Pace::parse("realtime").unwrap(), Pace::Realtime(1.0));
        assert_eq!(Pace::parse("realtime:2.5").unwrap(), Pace::Realtime(2.5));
        assert_eq!(Pace::parse("lockstep").unwrap(), Pace::Lockstep);
        assert!(Pace::parse("realtime:0").unwrap_err().to_string().contains("factor"));
        assert!(Pace::parse("slow").unwrap_err().to_string().contains("lockstep"));
    }
}
