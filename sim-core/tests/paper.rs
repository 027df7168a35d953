//! What the paper proves and MODEL.md specifies, checked on the built-in scenarios.

use sim_core::det_math::{cos, sin};
use sim_core::geometry::{cross, dot};
use sim_core::records;
use sim_core::scenario;
use sim_core::{
    fit_decay_rate, Body, InitialMode, Metrics, Model, ModelSpec, Prediction, Scenario, State, Vec3, World,
};

fn scenario(name: &str, overrides: &[&str]) -> Scenario {
    let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    Scenario::parse(scenario::builtin(name).expect("built-in"), &overrides, None).expect("valid scenario")
}

/// Runs to the scenario's end and returns `(t, metrics)` every `every`.
fn samples(sc: &Scenario) -> Vec<(f64, Metrics)> {
    let mut world = sc.world().unwrap();
    let spec = world.model().spec().clone();
    let mut out = vec![(world.time(), Metrics::of(&spec, world.state()))];
    while world.step_index() < sc.until_step() {
        world.step_n(sc.every_steps().min(sc.until_step() - world.step_index()));
        out.push((world.time(), Metrics::of(&spec, world.state())));
    }
    out
}

fn sup_d(samples: &[(f64, Metrics)], t0: f64, t1: f64) -> f64 {
    samples.iter().filter(|(t, _)| *t >= t0 && *t <= t1).map(|(_, m)| m.d).fold(0.0, f64::max)
}

fn rate(samples: &[(f64, Metrics)], t0: f64, t1: f64) -> f64 {
    fit_decay_rate(samples.iter().map(|(t, m)| (*t, m.d)), t0, t1).expect("samples in the window").rate
}

#[test]
fn exact_law_decays_at_the_predicted_rate_within_3_percent() {
    let sc = scenario("paper-complete-exact", &[]);
    let s = samples(&sc);
    let predicted = Prediction::new(sc.model().spec(), s[0].1.energy).distance_rate;
    assert!((predicted - 0.05).abs() < 1e-12, "mu/2 = c_p/2 for Fig 1/2, got {predicted}");
    let fitted = rate(&s, 40.0, 150.0);
    assert!((fitted / predicted - 1.0).abs() < 0.03, "fitted {fitted} vs predicted {predicted}");
}

#[test]
fn printed_law_still_rendezvous_but_more_slowly() {
    let exact = rate(&samples(&scenario("paper-complete-exact", &[])), 40.0, 150.0);
    let s = samples(&scenario("paper-complete", &[]));
    let printed = rate(&s, 40.0, 150.0);
    assert!(printed > 0.0, "d must still decay, fitted rate {printed}");
    assert!(printed < 0.97 * exact, "printed U1 ({printed}) should be slower than the exact law ({exact})");
    assert!(s.last().unwrap().1.d < 1e-2 * s[0].1.d, "no rendezvous: d(200) = {}", s.last().unwrap().1.d);
}

#[test]
fn energy_identity_holds_for_the_exact_law_and_fails_for_the_printed_one() {
    let balance = |law: &str| {
        let sc = scenario("paper-complete-exact", &["dt=0.001", "until=20.0", "every=0.5", &format!("law={law}")]);
        let s = samples(&sc);
        let e0 = s[0].1.energy;
        s.iter().map(|(_, m)| (m.energy + m.dissipated - e0).abs()).fold(0.0, f64::max)
    };
    let exact = balance("exact");
    assert!(exact < 1e-8, "E + ∫2 c_p E_k drifted by {exact}");
    let printed = balance("paper");
    assert!(printed > 1e-4, "with the printed law A_i ≠ 0, so the identity must fail; drift {printed}");
}

#[test]
fn practical_rendezvous_is_bounded_by_two_over_sqrt_cp_and_shrinks_with_cp() {
    let mut previous = f64::INFINITY;
    for c_p in [1.0, 2.0, 4.0, 8.0, 16.0, 32.0] {
        let sc = scenario("paper-practical", &[&format!("c_p={c_p:?}"), &format!("c_q={c_p:?}")]);
        let sup = sup_d(&samples(&sc), 50.0, 200.0);
        let bound = 2.0 / f64::sqrt(c_p);
        assert!(sup < bound, "c_p = {c_p}: sup d = {sup} ≥ 2/√c_p = {bound}");
        assert!(sup < previous, "c_p = {c_p}: sup d = {sup} did not decrease (previous {previous})");
        previous = sup;
    }
}

#[test]
fn without_alignment_tracking_fails() {
    let s = samples(&scenario("paper-no-alignment", &[]));
    let min = s.iter().filter(|(t, _)| *t >= 100.0).map(|(_, m)| m.d).fold(f64::INFINITY, f64::min);
    assert!(min > 0.5, "d fell to {min} on [100, 200]");
}

#[test]
fn flat_practical_distance_tends_to_the_closed_form() {
    let sc = scenario("flat-practical", &[]);
    let s = samples(&sc);
    let (a, c_q, c_p) = (0.5f64, 5.0f64, 0.1f64);
    let limit = (a * a / ((c_q - 1.0) * (c_q - 1.0) + c_p * c_p) + a * a / (c_q * c_q)).sqrt();
    let (t, m) = s.last().unwrap();
    assert_eq!(*t, 300.0);
    assert!((m.d - limit).abs() < 1e-4, "d(300) = {} vs closed form {limit}", m.d);
}

#[test]
fn flat_complete_decays_at_cp_over_two() {
    let sc = scenario("flat-complete", &[]);
    let s = samples(&sc);
    let fitted = rate(&s, 40.0, 150.0);
    assert!((fitted / 0.05 - 1.0).abs() < 0.03, "fitted {fitted}");
}

/// The target alone with u_γ = 0 moves along a great circle: `q(t) = q0 cos ωt + (p0/ω) sin ωt`.
#[test]
fn rk4_is_fourth_order_on_a_great_circle() {
    let error = |dt: f64| {
        let sc = scenario(
            "paper-complete-exact",
            &["target_law=constant", "u=[0.0, 0.0, 0.0]", &format!("dt={dt:?}"), "until=10.0", "every=10.0"],
        );
        let q0 = sc.initial().target().q;
        let p0 = sc.initial().target().p;
        let mut world = sc.world().unwrap();
        world.step_n(sc.until_step());
        let w = p0.norm();
        let t = world.time();
        let exact = q0 * cos(w * t) + p0 * (sin(w * t) / w);
        (world.state().target().q - exact).norm()
    };
    let errors: Vec<f64> = [0.1, 0.05, 0.025].iter().map(|&dt| error(dt)).collect();
    for pair in errors.windows(2) {
        let ratio = pair[0] / pair[1];
        assert!((12.0..20.0).contains(&ratio), "error ratio per halving {ratio} (errors {errors:?})");
    }
}

/// The flat target under `u_γ = a (cos t, sin t, 1)` has a closed form.
#[test]
fn rk4_is_fourth_order_on_the_flat_target() {
    let error = |dt: f64| {
        let sc = scenario("flat-complete", &[&format!("dt={dt:?}"), "until=10.0", "every=10.0"]);
        let (q0, p0) = (sc.initial().target().q, sc.initial().target().p);
        let mut world = sc.world().unwrap();
        world.step_n(sc.until_step());
        let (t, a) = (world.time(), 0.5);
        let exact = q0 + p0 * t + Vec3::new(1.0 - cos(t), t - sin(t), t * t / 2.0) * a;
        (world.state().target().q - exact).norm()
    };
    let errors: Vec<f64> = [0.2, 0.1, 0.05].iter().map(|&dt| error(dt)).collect();
    for pair in errors.windows(2) {
        let ratio = pair[0] / pair[1];
        assert!((12.0..20.0).contains(&ratio), "error ratio per halving {ratio} (errors {errors:?})");
    }
}

#[test]
fn control_laws_are_tangent_and_differ_by_the_centrifugal_term() {
    // The acceleration of one agent under each law, with the other terms switched off.
    let sc = scenario("paper-complete-exact", &[]);
    let accel = |law: &str| {
        let sc = scenario("paper-complete-exact", &[&format!("law={law}")]);
        let mut spec: ModelSpec = sc.model().spec().clone();
        spec.c_q = 0.0;
        spec.c_p = 0.0;
        spec.sigma = 0.0;
        let model = Model::new(spec).unwrap();
        let u = Vec3::new(0.5, 0.0, 0.5);
        let dy = model.derivative(&u, sc.initial());
        (dy.p().clone(), dy.target().p)
    };
    let (none, _) = accel("none");
    let (paper, _) = accel("paper");
    let (exact, _) = accel("exact");
    let y = sc.initial();
    let w = cross(&y.target().q, &y.target().p);
    for i in 0..y.n() {
        let q = y.q().get(i);
        let u_paper = paper.get(i) - none.get(i);
        let u_exact = exact.get(i) - none.get(i);
        assert!(dot(&u_paper, &q).abs() < 1e-12, "paper law not tangent at agent {i}");
        assert!(dot(&u_exact, &q).abs() < 1e-12, "exact law not tangent at agent {i}");
        let wq = dot(&w, &q);
        let centrifugal = (w - q * wq) * wq;
        assert!((u_paper - u_exact - centrifugal).norm() < 1e-12, "agent {i}");
        assert!(centrifugal.norm() > 1e-3, "the test data must make the laws differ");
    }
}

// The closed-form eigenvalues are checked against a numerical decomposition of M and M_∞ in
// `diagnostics`' unit tests (the matrices are internal).

// The golden hashes (paper-complete-exact at step 1000 was 0x1415_9a0f_6828_c740 with bits v1, the
// system libm's sin/cos) live in `golden.toml`, checked by `tests/golden.rs`.

#[test]
fn constant_kernel_and_cucker_smale_with_beta_zero_give_identical_bits() {
    let run = |kernel: &[&str]| {
        let mut world = scenario("paper-complete-exact", kernel).world().unwrap();
        world.step_n(2000);
        world.state().clone()
    };
    let constant = run(&["kernel=constant"]);
    let cs = run(&["kernel=cucker-smale", "beta=0.0"]);
    assert_eq!(constant, cs);
    let cs_half = run(&["kernel=cucker-smale", "beta=0.5"]);
    assert_ne!(constant, cs_half, "β must matter");
    // The mean field is the same model summed differently: close, not identical.
    let mean_field = run(&[]);
    let gap = constant.q().iter().zip(mean_field.q()).map(|(a, b)| (a - b).norm()).fold(0.0, f64::max);
    assert!(gap < 1e-10, "mean field and pairwise constant kernel differ by {gap}");
}

#[test]
fn a_run_split_in_two_halves_through_a_records_equals_the_run_in_one_piece() {
    let sc = scenario("paper-complete-exact", &[]);
    let mut whole = sc.world().unwrap();
    whole.step_n(3000);

    let mut first = sc.world().unwrap();
    first.step_n(1500);
    let mut csv = format!("{}\n", records::STATES_HEADER);
    records::write_state_rows(&mut csv, first.step_index(), first.time(), first.state());
    let rec = records::read_step(&csv, None).unwrap();
    let resumed = Scenario::parse(scenario::builtin("paper-complete-exact").unwrap(), &[], Some(rec)).unwrap();
    let mut second = resumed.world().unwrap();
    assert_eq!(second.step_index(), 1500);
    assert_eq!(second.state_hash(), first.state_hash(), "the CSV must round-trip the bits");
    second.step_n(1500);
    assert_eq!(second.state_hash(), whole.state_hash());
    assert_eq!(second.state().q(), whole.state().q());
}

#[test]
fn same_scenario_same_bits() {
    let sc = scenario("paper-flocking-complete", &[]);
    let mut a = sc.world().unwrap();
    let mut b = sc.world().unwrap();
    a.step_n(500);
    b.step_n(500);
    assert_eq!(a.state(), b.state());
}

#[test]
fn projection_keeps_bodies_on_the_sphere() {
    let sc = scenario("paper-complete-exact", &["projection=true", "until=50.0"]);
    let s = samples(&sc);
    let drift = s.iter().map(|(_, m)| m.norm_drift.max(m.tangent_drift)).fold(0.0, f64::max);
    assert!(drift < 1e-14, "drift {drift}");
    let plain = samples(&scenario("paper-complete-exact", &["until=50.0"]));
    let plain_drift = plain.iter().map(|(_, m)| m.norm_drift).fold(0.0, f64::max);
    assert!(plain_drift > 1e-12, "plain RK4 should drift measurably ({plain_drift})");
}

#[test]
fn raw_initial_data_are_taken_verbatim_and_projected_data_are_admissible() {
    let raw = scenario("paper-complete-exact", &["initial=raw"]);
    assert_eq!(raw.initial().target().q, Vec3::new(-0.6451, 0.6605, -0.3840));
    let projected = scenario("paper-complete-exact", &[]);
    for (q, p) in projected.initial().q().iter().zip(projected.initial().p()) {
        assert!((q.norm() - 1.0).abs() < 1e-15 && dot(&q, &p).abs() < 1e-15);
    }
}

#[test]
fn random_initial_data_are_admissible_and_seeded() {
    let a = scenario("large-random", &["random.n=500"]);
    let b = scenario("large-random", &["random.n=500"]);
    let c = scenario("large-random", &["random.n=500", "random.seed=7"]);
    assert_eq!(a.initial(), b.initial());
    assert_ne!(a.initial().q(), c.initial().q());
    assert_eq!(a.initial().n(), 500);
    for (q, p) in a.initial().q().iter().zip(a.initial().p()) {
        assert!((q.norm() - 1.0).abs() < 1e-14 && dot(&q, &p).abs() < 1e-14);
    }
}

#[test]
fn bad_parameters_name_the_key() {
    let text = scenario::builtin("paper-complete-exact").unwrap();
    let err = |o: &[&str]| {
        let o: Vec<String> = o.iter().map(|s| s.to_string()).collect();
        Scenario::parse(text, &o, None).unwrap_err().to_string()
    };
    assert!(err(&["c_pp=1"]).contains("c_pp"), "{}", err(&["c_pp=1"]));
    assert!(err(&["c_p=-1"]).contains("c_p"));
    assert!(err(&["c_p=nan"]).contains("c_p"), "{}", err(&["c_p=nan"]));
    assert!(err(&["dt=0"]).contains("dt"));
    assert!(err(&["law=exactly"]).contains("exactly"));
    assert!(err(&["model=flat"]).contains("law"), "exact law on the flat model: {}", err(&["model=flat"]));
    assert!(err(&["data.p=[[0.0, 0.0, 0.0]]"]).contains("data.p"));
    assert!(err(&[
        "data.q=[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]",
        "initial=raw"
    ])
    .contains("agent 0"));
    assert!(err(&["every=0.015"]).contains("every"));
    assert!(err(&["random.n=3"]).contains("random"), "both data and random: {}", err(&["random.n=3"]));
    assert!(err(&["nokey"]).contains("key=value"));
}

#[test]
fn bad_initial_data_are_refused() {
    let target = Body { q: Vec3::new(1.0, 0.0, 0.0), p: Vec3::zeros() };
    let e = State::new(target, vec![Vec3::new(f64::NAN, 0.0, 0.0)], vec![Vec3::zeros()], InitialMode::Raw);
    assert!(e.unwrap_err().to_string().contains("agent 0 q"));
    let e = State::new(target, vec![Vec3::x()], vec![], InitialMode::Raw);
    assert!(e.is_err());
    let e = State::new(target, vec![Vec3::zeros()], vec![Vec3::zeros()], InitialMode::Projected);
    assert!(e.unwrap_err().to_string().contains("zero vector"));
    let sc = scenario("paper-complete-exact", &[]);
    let mut spec = sc.model().spec().clone();
    spec.n = 0;
    assert!(Model::new(spec).is_err());
    let e = World::new(
        sc.model().clone(),
        sc.initial().clone(),
        sim_core::StepConfig {
            dt: -1.0,
            projection: false,
            threads: 1,
            vector_unit: None,
            schedule: Default::default(),
        },
    );
    assert!(e.unwrap_err().to_string().contains("dt"));
}
