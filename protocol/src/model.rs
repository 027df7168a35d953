//! The model's fields of [`RunInfo`] to and from sim-core's [`ModelSpec`], in one place (the
//! server writes them, every Rust client reads them; the feature `model`, which brings
//! sim-core).

use crate::{CooperationKind, LawKind, ModelKind, RunInfo, TargetLawKind, UnknownValue};
use sim_core::{ControlLaw, Cooperation, Geometry, Kernel, ModelSpec, TargetLaw, Vec3};

/// Why [`model_spec`] cannot rebuild a model from run information.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelInfoError {
    /// A code this build does not know.
    #[error(transparent)]
    Unknown(#[from] UnknownValue),
    /// More agents than this machine's addresses can count.
    #[error("N = {0} does not fit in this machine's address space")]
    TooMany(u64),
}

/// Writes `spec` into the model's fields of `info` (n, geometry, law, cooperation, the
/// coefficients, the target law and its constant input), with `target_a` the amplitude of the
/// periodic law: the scenario's even when the target is driven otherwise, since a client can
/// drive that law.
pub fn set_model(info: &mut RunInfo, spec: &ModelSpec, target_a: f64) {
    let (cooperation, beta) = match spec.cooperation {
        Cooperation::MeanField => (CooperationKind::MeanField, 0.0),
        Cooperation::Pairwise(Kernel::Constant) => (CooperationKind::Constant, 0.0),
        Cooperation::Pairwise(Kernel::CuckerSmale { beta }) => (CooperationKind::CuckerSmale, beta),
    };
    let (target_law, target_u) = match spec.target_law {
        TargetLaw::Periodic { .. } => (TargetLawKind::Periodic, [0.0; 3]),
        TargetLaw::Constant(u) => (TargetLawKind::Constant, u.into()),
        TargetLaw::External => (TargetLawKind::External, [0.0; 3]),
    };
    info.n = spec.n as u64;
    info.model = match spec.geometry {
        Geometry::Sphere => ModelKind::Sphere,
        Geometry::Flat => ModelKind::Flat,
    } as u32;
    info.law = match spec.law {
        ControlLaw::None => LawKind::None,
        ControlLaw::Paper => LawKind::Paper,
        ControlLaw::Exact => LawKind::Exact,
        ControlLaw::MatchTarget => LawKind::Target,
    } as u32;
    info.cooperation = cooperation as u32;
    info.target_law = target_law as u32;
    (info.sigma, info.beta, info.c_q, info.c_p, info.psi, info.k0) =
        (spec.sigma, beta, spec.c_q, spec.c_p, spec.psi, spec.k0);
    info.target_a = target_a;
    info.target_u = target_u;
}

/// The server's model, rebuilt exactly from its run information (for diagnostics and the
/// theory's predictions): the inverse of [`set_model`].
pub fn model_spec(info: &RunInfo) -> Result<ModelSpec, ModelInfoError> {
    let u = info.target_u;
    Ok(ModelSpec {
        geometry: match ModelKind::try_from(info.model)? {
            ModelKind::Sphere => Geometry::Sphere,
            ModelKind::Flat => Geometry::Flat,
        },
        n: usize::try_from(info.n).map_err(|_| ModelInfoError::TooMany(info.n))?,
        sigma: info.sigma,
        cooperation: match CooperationKind::try_from(info.cooperation)? {
            CooperationKind::MeanField => Cooperation::MeanField,
            CooperationKind::Constant => Cooperation::Pairwise(Kernel::Constant),
            CooperationKind::CuckerSmale => Cooperation::Pairwise(Kernel::CuckerSmale { beta: info.beta }),
        },
        c_q: info.c_q,
        c_p: info.c_p,
        psi: info.psi,
        k0: info.k0,
        law: match LawKind::try_from(info.law)? {
            LawKind::None => ControlLaw::None,
            LawKind::Paper => ControlLaw::Paper,
            LawKind::Exact => ControlLaw::Exact,
            LawKind::Target => ControlLaw::MatchTarget,
        },
        target_law: match TargetLawKind::try_from(info.target_law)? {
            TargetLawKind::Periodic => TargetLaw::Periodic { a: info.target_a },
            TargetLawKind::Constant => TargetLaw::Constant(Vec3::new(u[0], u[1], u[2])),
            TargetLawKind::External => TargetLaw::External,
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use sim_core::{scenario, Scenario};

    /// Every built-in scenario, and variants of each kind of every field, go to run
    /// information and back unchanged, bit for bit.
    #[test]
    fn every_scenario_and_variant_round_trips_through_run_info() {
        let variants: &[&[&str]] = &[
            &[],
            &["kernel=constant"],
            &["kernel=cucker-smale", "beta=0.37"],
            &["law=none", "k0=0.25", "psi=0.5"],
            &["law=exact"],
            &["target_law=constant", "u=[0.1, -0.2, 0.3]"],
            &["target_law=external"],
            &["model=flat", "law=target"],
            &["model=flat", "law=none", "kernel=cucker-smale", "beta=1.5"],
        ];
        let mut checked = 0;
        for (name, text) in scenario::BUILTIN {
            for set in variants {
                let mut set: Vec<String> = set.iter().map(|s| s.to_string()).collect();
                if text.contains("[random]") {
                    set.push("random.n=50".into());
                }
                let Ok(sc) = Scenario::parse(text, &set, None) else { continue };
                let spec = sc.model().spec();
                let a = match spec.target_law {
                    TargetLaw::Periodic { a } => a,
                    _ => 0.75,
                };
                let mut info = RunInfo::default();
                set_model(&mut info, spec, a);
                let back = model_spec(&info).unwrap_or_else(|e| panic!("{name} {set:?}: {e}"));
                assert_eq!(format!("{back:?}"), format!("{spec:?}"), "{name} {set:?}");
                assert_eq!(&back, spec, "{name} {set:?}");
                checked += 1;
            }
        }
        assert!(checked >= 60, "only {checked} round trips");
        let info = RunInfo { model: 99, ..RunInfo::default() };
        assert!(matches!(model_spec(&info), Err(ModelInfoError::Unknown(_))));
    }
}
