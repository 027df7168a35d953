//! The core's invariants as absences (ARCHITECTURE.md): no IO, no clock, no FMA, no hash maps.

/// Every `.rs` file under `sim-core/src`, modules in folders included.
fn source_files() -> Vec<std::path::PathBuf> {
    let mut dirs = vec![std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("src")];
    let mut files = Vec::new();
    while let Some(dir) = dirs.pop() {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                dirs.push(path);
            } else if path.extension().is_some_and(|e| e == "rs") {
                files.push(path);
            }
        }
    }
    files.sort();
    files
}

#[test]
fn sim_core_source_uses_no_banned_operations() {
    let banned = [
        ("mul_add", "FMA changes rounding"),
        // The intrinsics' fused multiply-adds (`_mm256_fmadd_pd`, …) and the feature itself.
        ("fmadd", "FMA changes rounding"),
        ("fmsub", "FMA changes rounding"),
        ("fnmadd", "FMA changes rounding"),
        ("fnmsub", "FMA changes rounding"),
        ("\"fma\"", "FMA changes rounding"),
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
    let mut found = Vec::new();
    let mut files = 0;
    for path in source_files() {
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

/// Every transcendental function of the simulation comes from `det_math` (the pure-Rust libm):
/// the system's libm chooses FMA variants by CPU at run time, so its `sin`, `cos` and `pow` gave
/// different bits on different x86-64 CPUs. Only `+ − × ÷` and `sqrt`, correctly rounded IEEE
/// operations, are used directly.
#[test]
fn transcendental_functions_come_from_det_math_only() {
    const ALLOWED: &str = "det_math.rs";
    let functions = [
        "sin", "cos", "tan", "sin_cos", "asin", "acos", "atan", "atan2", "sinh", "cosh", "tanh", "asinh", "acosh",
        "atanh", "exp", "exp2", "exp_m1", "ln", "ln_1p", "log", "log2", "log10", "powf", "powi", "cbrt", "hypot",
    ];
    let mut needles: Vec<String> = functions.iter().flat_map(|f| [format!(".{f}("), format!("::{f}(")]).collect();
    needles.push("mul_add".into());
    let (mut found, mut files, mut routed) = (Vec::new(), 0, false);
    for path in source_files() {
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        let text = std::fs::read_to_string(&path).unwrap();
        files += 1;
        for (line_no, line) in text.lines().enumerate() {
            let code = line.split("//").next().unwrap_or("");
            if name == ALLOWED {
                routed |= code.contains("libm::");
                // det_math itself calls libm only, never the standard library's functions.
                for f in &functions {
                    if code.contains(&format!(".{f}(")) {
                        found.push(format!("{}:{}: `.{f}(` in det_math (call libm)", path.display(), line_no + 1));
                    }
                }
                continue;
            }
            if code.contains("libm::") {
                found.push(format!("{}:{}: `libm::` outside det_math", path.display(), line_no + 1));
            }
            for needle in &needles {
                // `det_math::sin(` is the allowed way.
                if code.replace(&format!("det_math{needle}"), "").contains(needle.as_str()) {
                    found.push(format!("{}:{}: `{needle}` (use det_math)", path.display(), line_no + 1));
                }
            }
        }
    }
    assert!(files >= 5, "scanned only {files} files");
    assert!(routed, "det_math must call libm");
    assert!(found.is_empty(), "transcendental functions outside det_math:\n{}", found.join("\n"));
}
