use spheretrack_tests::{bin, run_with_watchdog, TestDir};
use std::process::{Command, Output};
use std::time::Duration;

fn sim_server(args: &[&str]) -> Output {
    run_with_watchdog(Command::new(bin("sim-server")).args(args), Duration::from_secs(120))
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn summary_value(summary: &str, label: &str) -> f64 {
    let line = summary.lines().find(|l| l.starts_with(label)).unwrap_or_else(|| panic!("no `{label}` in\n{summary}"));
    line[label.len()..].split_whitespace().next().unwrap().parse().unwrap()
}

#[test]
fn run_prints_the_measured_and_predicted_decay_rate() {
    let out = sim_server(&["run", "--scenario", "paper-complete-exact"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let s = stdout(&out);
    let fitted = summary_value(&s, "decay rate");
    let predicted = summary_value(&s, "predicted rate");
    assert_eq!(predicted, 0.05);
    assert!((fitted / predicted - 1.0).abs() < 0.03, "{s}");
}

#[test]
fn metrics_and_states_files_have_the_documented_format() {
    let dir = TestDir::new("formats");
    let (m, st) = (dir.path("m.csv"), dir.path("s.csv"));
    let out = sim_server(&[
        "run",
        "--scenario",
        "paper-practical",
        "--until",
        "2",
        "--every",
        "0.5",
        "--metrics",
        m.to_str().unwrap(),
        "--states",
        st.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let metrics = std::fs::read_to_string(&m).unwrap();
    let mut lines = metrics.lines();
    assert!(lines.next().unwrap().starts_with("step,t,d,d_p,energy,norm_drift,tangent_drift"));
    let times: Vec<f64> = lines.map(|l| l.split(',').nth(1).unwrap().parse().unwrap()).collect();
    assert_eq!(times, vec![0.0, 0.5, 1.0, 1.5, 2.0]);

    let states = std::fs::read_to_string(&st).unwrap();
    let rows: Vec<&str> = states.lines().collect();
    assert_eq!(rows[0], "step,t,body,qx,qy,qz,px,py,pz");
    assert_eq!(rows.len(), 1 + 5 * 7, "5 samples of a target and 6 agents");
    assert!(rows[1].starts_with("0,0,target,"));
    assert!(rows[7].starts_with("0,0,5,"));
    assert!(rows.last().unwrap().starts_with("200,2,5,"));
}

#[test]
fn a_run_continued_from_its_records_matches_the_run_in_one_piece() {
    let dir = TestDir::new("continue");
    let (half, whole, rest) = (dir.path("half.csv"), dir.path("whole.csv"), dir.path("rest.csv"));
    let p = |x: &std::path::PathBuf| x.to_str().unwrap().to_string();
    let ok = |o: Output| assert!(o.status.success(), "{}", stderr(&o));
    ok(sim_server(&[
        "run",
        "--scenario",
        "paper-complete-exact",
        "--until",
        "20",
        "--every",
        "10",
        "--states",
        &p(&whole),
    ]));
    ok(sim_server(&[
        "run",
        "--scenario",
        "paper-complete-exact",
        "--until",
        "10",
        "--every",
        "10",
        "--states",
        &p(&half),
    ]));
    ok(sim_server(&[
        "run",
        "--scenario",
        "paper-complete-exact",
        "--init",
        &p(&half),
        "--init-step",
        "1000",
        "--until",
        "20",
        "--every",
        "10",
        "--states",
        &p(&rest),
    ]));
    let last_rows = |path: &std::path::PathBuf| {
        let text = std::fs::read_to_string(path).unwrap();
        text.lines().filter(|l| l.starts_with("2000,")).map(str::to_string).collect::<Vec<_>>()
    };
    let (a, b) = (last_rows(&whole), last_rows(&rest));
    assert_eq!(a.len(), 7);
    assert_eq!(a, b, "the continued run must reproduce every bit");
}

#[test]
fn bad_scenario_files_fail_with_a_message_naming_the_key() {
    let dir = TestDir::new("badfile");
    let text = sim_core_scenario_text().replace("c_p = 0.1", "c_pp = 0.1");
    let path = dir.path("typo.toml");
    std::fs::write(&path, text).unwrap();
    let out = sim_server(&["run", "--scenario", path.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("c_pp"), "{}", stderr(&out));

    std::fs::write(&path, "name = \"x\"\nlaw = \"exact\"\n").unwrap();
    let out = sim_server(&["run", "--scenario", path.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("c_q"), "missing key must be named: {}", stderr(&out));

    let out = sim_server(&["run", "--scenario", "no-such-scenario"]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("paper-complete-exact"), "lists the built-ins: {}", stderr(&out));
}

#[test]
fn bad_set_values_fail_with_a_message_naming_the_key() {
    for (set, key) in [
        ("c_p=-2", "c_p"),
        ("c_p=fast", "c_p"),
        ("sigma=inf", "sigma"),
        ("k0=1e4x", "k0"),
        ("colour=red", "colour"),
        ("law=optimal", "optimal"),
        ("dt=0", "dt"),
        ("random.n=0", "random"),
    ] {
        let out = sim_server(&["run", "--scenario", "paper-complete-exact", "--set", set]);
        assert_eq!(out.status.code(), Some(2), "--set {set} must fail");
        assert!(stderr(&out).contains(key), "--set {set}: message must name `{key}`: {}", stderr(&out));
    }
}

#[test]
fn sizes_that_cannot_fit_are_refused_with_the_figures_not_an_abort() {
    for n in ["100000000000", "200000000"] {
        let set = format!("random.n={n}");
        for cmd in [vec!["run"], vec!["serve", "--prefix", "st_toolarge_"]] {
            let mut args = cmd.clone();
            args.extend(["--scenario", "large-random", "--set", &set]);
            let out = sim_server(&args);
            let err = stderr(&out);
            assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
            assert!(err.contains(&format!("{n} agents need about")) && err.contains("GiB is available"), "{err}");
            assert!(!err.contains("panicked") && !err.contains("memory allocation"), "{err}");
        }
    }
    // The snapshot service is checked against /dev/shm before anything is created.
    let out = sim_server(&[
        "serve",
        "--scenario",
        "large-random",
        "--set",
        "random.n=1000000",
        "--max-subscribers",
        "400",
        "--prefix",
        "st_toolarge_",
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("of shared memory for 802 snapshots of 1000000 agents"), "{}", stderr(&out));
}

#[test]
fn the_vector_unit_is_reported_and_a_bad_one_is_named() {
    let out = sim_server(&["run", "--scenario", "paper-complete-exact", "--until", "1", "--vector-unit", "baseline"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("on 1 thread(s), baseline"), "{}", stdout(&out));
    let out = sim_server(&["run", "--scenario", "paper-complete-exact", "--vector-unit", "sse9"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("--vector-unit: unknown vector unit `sse9`"), "{}", stderr(&out));
}

#[test]
fn the_schedules_give_the_same_records_and_a_bad_one_is_refused() {
    let dir = TestDir::new("schedule");
    let mut outputs = Vec::new();
    for schedule in ["stages", "streaming"] {
        let states = dir.path(&format!("{schedule}.csv"));
        let out = sim_server(&[
            "run",
            "--scenario",
            "paper-complete-exact",
            "--until",
            "2",
            "--schedule",
            schedule,
            "--states",
            states.to_str().unwrap(),
        ]);
        assert!(out.status.success(), "{}", stderr(&out));
        assert!(stdout(&out).contains(&format!(", {schedule}\n")), "{}", stdout(&out));
        outputs.push(std::fs::read_to_string(&states).unwrap());
    }
    assert!(outputs[0].lines().count() > 100);
    assert_eq!(outputs[0], outputs[1], "the states CSVs differ between the schedules");
    let out = sim_server(&["run", "--scenario", "paper-complete-exact", "--schedule", "streaming", "--set", "psi=1"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("the streaming schedule needs"), "{}", stderr(&out));
}

fn sim_core_scenario_text() -> String {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/paper-complete-exact.toml");
    std::fs::read_to_string(path).unwrap()
}

#[test]
fn a_blown_up_run_says_so_instead_of_failing() {
    // k0 = 1e4 is stiff (frequency 100): dt = 0.05 is far beyond RK4's stability limit.
    let out = sim_server(&["run", "--scenario", "paper-no-alignment-feedback", "--dt", "0.05", "--until", "20"]);
    assert!(out.status.success(), "the step never fails: {}", stderr(&out));
    assert!(stdout(&out).contains("no longer finite"), "{}", stdout(&out));
}
