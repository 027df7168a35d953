//! The core's invariants as absences (ARCHITECTURE.md): no IO, no clock, no FMA, no hash maps.

#[test]
fn sim_core_source_uses_no_banned_operations() {
    let banned = [
        ("mul_add", "FMA changes rounding"),
        ("Instant", "sim-core reads no clock"),
        ("SystemTime", "sim-core reads no clock"),
        ("HashMap", "iteration order breaks determinism"),
        ("HashSet", "iteration order breaks determinism"),
        ("std::fs", "sim-core does no IO"),
        ("std::io", "sim-core does no IO"),
        ("std::net", "sim-core does no IO"),
        ("println!", "sim-core does no IO"),
        ("eprintln!", "sim-core does no IO"),
        ("iceoryx2", "only sim-server and clients know iceoryx2"),
        ("clap", "sim-core is not a command-line program"),
        ("static mut", "sim-core has no global state"),
    ];
    let src = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut found = Vec::new();
    let mut files = 0;
    for entry in std::fs::read_dir(&src).unwrap() {
        let path = entry.unwrap().path();
        let text = std::fs::read_to_string(&path).unwrap();
        files += 1;
        for (line_no, line) in text.lines().enumerate() {
            let code = line.split("//").next().unwrap_or("");
            for (word, why) in banned {
                if code.contains(word) {
                    found.push(format!("{}:{}: `{word}` ({why})", path.display(), line_no + 1));
                }
            }
        }
    }
    assert!(files >= 5, "scanned only {files} files");
    assert!(found.is_empty(), "banned operations in sim-core:\n{}", found.join("\n"));
    let manifest =
        std::fs::read_to_string(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("Cargo.toml")).unwrap();
    for dep in ["iceoryx2", "clap", "serde_json", "tracing"] {
        assert!(!manifest.contains(dep), "sim-core must not depend on {dep}");
    }
}
