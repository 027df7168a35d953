//! The drift test of `PROTOCOL.md`: its type tables, its enum tables and the protocol hash it
//! states must equal what `sim_protocol::layout` derives from the declarations. A failure names
//! the section and the row; update PROTOCOL.md (or the code) until the two agree.
//!
//! The parser reads only what the specification promises to keep machine-checkable:
//! `### \`Name\`` sections with a `Type name …, size …, align ….` line and a five-column table,
//! `### enum \`Name\` (u32)` sections with a three-column table, the `**Current version:**`
//! line, and the ```` ```text canonical-layout ```` excerpt.

use sim_protocol::layout::{canonical_layout, enums, types, EnumTable, TypeLayout};
use sim_protocol::{protocol_hash, SCHEMA_VERSION};

const SPEC_PATH: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../PROTOCOL.md");
const TYPE_HEADER: [&str; 5] = ["offset", "size", "field", "type", "unit / meaning / valid values"];
const ENUM_HEADER: [&str; 3] = ["value", "name", "meaning"];
const FIX: &str = "update PROTOCOL.md (or the code)";

/// One line of a markdown table: its line number (from 1) and its cells, `\|` unescaped.
struct Row {
    line: usize,
    cells: Vec<String>,
}

/// A `### \`Name\`` or `### enum \`Name\` (u32)` section.
struct Section {
    line: usize,
    name: String,
    /// Type sections: (type name, size, align) from the `Type name` line.
    head: Option<(String, usize, usize)>,
    /// The first table of the section, header and separator included.
    table: Vec<Row>,
    table_done: bool,
}

#[derive(Default)]
struct Spec {
    types: Vec<Section>,
    enums: Vec<Section>,
    /// (line, schema, protocol hash) of the `**Current version:**` line.
    version: Option<(usize, u32, u64)>,
    /// The `text canonical-layout` code block.
    excerpt: Option<String>,
}

fn split_cells(line: &str) -> Vec<String> {
    let inner = line.trim().trim_start_matches('|');
    let inner = inner.strip_suffix('|').filter(|s| !s.ends_with('\\')).unwrap_or(inner);
    let mut cells = vec![String::new()];
    let mut chars = inner.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            '\\' if chars.peek() == Some(&'|') => {
                chars.next();
                cells.last_mut().expect("one cell").push('|');
            }
            '|' => cells.push(String::new()),
            _ => cells.last_mut().expect("one cell").push(c),
        }
    }
    cells.iter().map(|c| c.trim().to_string()).collect()
}

fn join_cells(cells: &[String]) -> String {
    let escaped: Vec<String> = cells.iter().map(|c| c.replace('|', "\\|")).collect();
    format!("| {} |", escaped.join(" | "))
}

/// `prefix NAME suffix`: the text between `prefix` and `suffix`.
fn between<'a>(s: &'a str, prefix: &str, suffix: &str) -> Option<&'a str> {
    let rest = &s[s.find(prefix)? + prefix.len()..];
    Some(&rest[..rest.find(suffix)?])
}

/// `spheretrack::X`, size 432, align 8.` (after `Type name \``): (type name, size, align).
fn parse_head(rest: &str) -> Option<(String, usize, usize)> {
    let (type_name, rest) = rest.split_once('`')?;
    let (size, align) = rest.strip_prefix(", size ")?.split_once(", align ")?;
    Some((type_name.to_string(), size.parse().ok()?, align.strip_suffix('.')?.parse().ok()?))
}

fn parse(text: &str) -> Spec {
    let mut spec = Spec::default();
    // Which list the current section is in: Some(true) types, Some(false) enums.
    let mut current: Option<bool> = None;
    let mut fence: Option<String> = None;
    for (i, line) in text.lines().enumerate() {
        let line_no = i + 1;
        if line.starts_with("```") {
            match fence.take() {
                Some(block) => {
                    if let Some(body) = block.strip_prefix("canonical-layout\n").filter(|_| spec.excerpt.is_none()) {
                        spec.excerpt = Some(body.to_string());
                    }
                }
                None => {
                    let info = line.trim_start_matches('`').trim();
                    let tag = if info == "text canonical-layout" { "canonical-layout\n" } else { "other\n" };
                    fence = Some(tag.to_string());
                }
            }
            continue;
        }
        if let Some(block) = fence.as_mut() {
            block.push_str(line);
            block.push('\n');
            continue;
        }
        if line.starts_with('#') {
            current = None;
            let section = |name: &str| Section {
                line: line_no,
                name: name.to_string(),
                head: None,
                table: Vec::new(),
                table_done: false,
            };
            if let Some(rest) = line.strip_prefix("### enum `") {
                if let Some(name) = rest.strip_suffix("` (u32)") {
                    spec.enums.push(section(name));
                    current = Some(false);
                }
            } else if let Some(name) = line.strip_prefix("### `").and_then(|r| r.strip_suffix('`')) {
                spec.types.push(section(name));
                current = Some(true);
            }
            continue;
        }
        if line.starts_with("**Current version:**") {
            let schema = between(line, "schema `", "`").and_then(|s| s.parse().ok());
            let hash = between(line, "protocol_hash `0x", "`").and_then(|h| u64::from_str_radix(h, 16).ok());
            if let (Some(schema), Some(hash)) = (schema, hash) {
                spec.version = Some((line_no, schema, hash));
            }
            continue;
        }
        let section = match current {
            Some(true) => spec.types.last_mut(),
            Some(false) => spec.enums.last_mut(),
            None => None,
        };
        let Some(section) = section else { continue };
        if let Some(rest) = line.strip_prefix("Type name `") {
            section.head = parse_head(rest);
        } else if line.starts_with('|') && !section.table_done {
            section.table.push(Row { line: line_no, cells: split_cells(line) });
        } else if !section.table.is_empty() {
            section.table_done = true;
        }
    }
    spec
}

/// Checks the table's header and separator; returns its data rows.
fn data_rows<'a>(s: &'a Section, header: &[&str], errors: &mut Vec<String>) -> &'a [Row] {
    let Some(first) = s.table.first() else {
        errors.push(format!("PROTOCOL.md line {}, section `{}`: no table; {FIX}", s.line, s.name));
        return &[];
    };
    if first.cells != header {
        errors.push(format!(
            "PROTOCOL.md line {}, section `{}`: the table header must be `{}`; update PROTOCOL.md",
            first.line,
            s.name,
            join_cells(&header.iter().map(|h| h.to_string()).collect::<Vec<_>>())
        ));
    }
    let separator_ok =
        s.table.get(1).is_some_and(|r| r.cells.iter().all(|c| !c.is_empty() && c.chars().all(|ch| "-:".contains(ch))));
    if !separator_ok {
        errors.push(format!("PROTOCOL.md line {}, section `{}`: no `|---|` line under the header", first.line, s.name));
        return &s.table[1..];
    }
    &s.table[2..]
}

/// Compares a section's data rows with the code's, cell by cell (the spec's extra cells, such as
/// a type's description, are not compared).
fn compare_rows(kind: &str, s: &Section, rows: &[Row], expected: &[Vec<String>], errors: &mut Vec<String>) {
    let width = expected.first().map_or(0, Vec::len);
    for i in 0..rows.len().max(expected.len()) {
        let spec_row = rows.get(i);
        let spec_cells = spec_row.map(|r| r.cells[..r.cells.len().min(width)].to_vec());
        let line = spec_row.map_or(s.table.last().map_or(s.line, |r| r.line), |r| r.line);
        match (spec_cells, expected.get(i)) {
            (Some(got), Some(want)) if got == *want => {}
            (Some(got), Some(want)) => errors.push(format!(
                "PROTOCOL.md line {line}, {kind} `{}`, row {}: the spec has `{}`, the code has `{}`; {FIX}",
                s.name,
                i + 1,
                join_cells(&got),
                join_cells(want)
            )),
            (Some(got), None) => errors.push(format!(
                "PROTOCOL.md line {line}, {kind} `{}`, row {}: `{}` is not in the code; {FIX}",
                s.name,
                i + 1,
                join_cells(&got)
            )),
            (None, Some(want)) => errors.push(format!(
                "PROTOCOL.md line {line}, {kind} `{}`, row {}: missing `{}`; {FIX}",
                s.name,
                i + 1,
                join_cells(want)
            )),
            (None, None) => {}
        }
    }
}

/// The sections of one kind: the same names in the same order as the code.
fn compare_names(kind: &str, spec: &[Section], code: &[&str], errors: &mut Vec<String>) {
    let names: Vec<&str> = spec.iter().map(|s| s.name.as_str()).collect();
    if names != code {
        errors.push(format!(
            "PROTOCOL.md has the {kind} sections {names:?}, the code has {code:?} (in this order); {FIX}"
        ));
    }
}

fn check_type(s: &Section, t: &TypeLayout, errors: &mut Vec<String>) {
    let want = (t.type_name.to_string(), t.size, t.align);
    match &s.head {
        Some(head) if *head == want => {}
        Some((name, size, align)) => errors.push(format!(
            "PROTOCOL.md line {}, type `{}`: the spec has type name `{name}`, size {size}, align {align}; the code \
             has `{}`, size {}, align {}; {FIX}",
            s.line, s.name, want.0, want.1, want.2
        )),
        None => errors.push(format!(
            "PROTOCOL.md line {}, type `{}`: no line `Type name `{}`, size {}, align {}.`; update PROTOCOL.md",
            s.line, s.name, want.0, want.1, want.2
        )),
    }
    let rows = data_rows(s, &TYPE_HEADER, errors);
    for r in rows {
        if r.cells.len() != TYPE_HEADER.len() || r.cells[4].is_empty() {
            errors.push(format!(
                "PROTOCOL.md line {}, type `{}`: a row needs five cells, the last one describing the field; \
                 update PROTOCOL.md",
                r.line, s.name
            ));
        }
    }
    let expected: Vec<Vec<String>> = t
        .fields
        .iter()
        .map(|f| vec![f.offset.to_string(), f.size.to_string(), f.name.to_string(), f.ty.to_string()])
        .collect();
    compare_rows("type", s, rows, &expected, errors);
}

fn check_enum(s: &Section, e: &EnumTable, errors: &mut Vec<String>) {
    let rows = data_rows(s, &ENUM_HEADER, errors);
    let expected: Vec<Vec<String>> =
        e.values.iter().map(|(v, name, text)| vec![v.to_string(), name.to_string(), text.to_string()]).collect();
    compare_rows("enum", s, rows, &expected, errors);
}

/// The canonical layout text rebuilt from the spec's own tables (section 2 of PROTOCOL.md).
fn canonical_from_spec(spec: &Spec, schema: u32) -> String {
    let mut s = format!("schema {schema}\n");
    for t in &spec.types {
        let (type_name, size, align) = t.head.clone().unwrap_or_default();
        s += &format!("type {} {type_name} {size} {align}\n", t.name);
        for r in t.table.iter().skip(2) {
            let c = |i: usize| r.cells.get(i).map_or("", String::as_str);
            s += &format!("  field {} {} {} {}\n", c(2), c(0), c(1), c(3));
        }
    }
    for e in &spec.enums {
        s += &format!("enum {}\n", e.name);
        for r in e.table.iter().skip(2) {
            let c = |i: usize| r.cells.get(i).map_or("", String::as_str);
            s += &format!("  value {} {}\n", c(0), c(1));
        }
    }
    s
}

/// 64-bit FNV-1a, as PROTOCOL.md section 2 defines it.
fn fnv1a(text: &str) -> u64 {
    text.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3))
}

/// Every disagreement between the specification `text` and the code.
fn check(text: &str) -> Vec<String> {
    let spec = parse(text);
    let mut errors = Vec::new();

    // Enough was parsed that the comparisons below cannot pass on an empty or mangled file.
    if spec.types.len() < 9 || spec.enums.len() < 11 {
        errors.push(format!(
            "PROTOCOL.md: parsed only {} type sections and {} enum sections (expected at least 9 and 11); \
             were the `### Name` headings changed? update PROTOCOL.md",
            spec.types.len(),
            spec.enums.len()
        ));
    }

    let code_types = types();
    let code_enums = enums();
    compare_names("type", &spec.types, &code_types.iter().map(|t| t.name).collect::<Vec<_>>(), &mut errors);
    compare_names("enum", &spec.enums, &code_enums.iter().map(|e| e.name).collect::<Vec<_>>(), &mut errors);
    for t in &code_types {
        match spec.types.iter().find(|s| s.name == t.name) {
            Some(s) => check_type(s, t, &mut errors),
            None => errors.push(format!("PROTOCOL.md: no section ### `{}`; {FIX}", t.name)),
        }
    }
    for e in &code_enums {
        match spec.enums.iter().find(|s| s.name == e.name) {
            Some(s) => check_enum(s, e, &mut errors),
            None => errors.push(format!("PROTOCOL.md: no section ### enum `{}` (u32); {FIX}", e.name)),
        }
    }

    match spec.version {
        None => errors.push(
            "PROTOCOL.md: no line `**Current version:** schema `N`, protocol_hash `0x…`.`; update PROTOCOL.md"
                .to_string(),
        ),
        Some((line, schema, hash)) => {
            if schema != SCHEMA_VERSION {
                errors.push(format!(
                    "PROTOCOL.md line {line}: schema {schema}, the code has SCHEMA_VERSION {SCHEMA_VERSION}; {FIX}"
                ));
            }
            if hash != protocol_hash() {
                errors.push(format!(
                    "PROTOCOL.md line {line}: protocol_hash 0x{hash:016x}, the code has 0x{:016x}; {FIX}",
                    protocol_hash()
                ));
            }
            // A client in another language computes the hash from the tables as section 2 says:
            // that recipe, applied to the spec's own tables, must give the hash it states.
            let own = fnv1a(&canonical_from_spec(&spec, schema));
            if own != hash {
                errors.push(format!(
                    "PROTOCOL.md line {line}: the recipe of section 2 applied to the spec's tables gives \
                     protocol_hash 0x{own:016x}, not the 0x{hash:016x} stated; update PROTOCOL.md"
                ));
            }
        }
    }

    match &spec.excerpt {
        Some(excerpt) if excerpt.lines().count() >= 3 && canonical_layout().starts_with(excerpt.as_str()) => {}
        Some(_) => errors.push(format!(
            "PROTOCOL.md: the `text canonical-layout` block must be the first lines of canonical_layout():\n{}; {FIX}",
            canonical_layout().lines().take(6).collect::<Vec<_>>().join("\n")
        )),
        None => errors.push("PROTOCOL.md: no ```text canonical-layout block; update PROTOCOL.md".to_string()),
    }
    errors
}

fn spec_text() -> String {
    std::fs::read_to_string(SPEC_PATH).unwrap_or_else(|e| panic!("cannot read {SPEC_PATH}: {e}"))
}

#[test]
fn protocol_md_matches_the_code() {
    let errors = check(&spec_text());
    assert!(errors.is_empty(), "PROTOCOL.md and sim_protocol disagree:\n- {}", errors.join("\n- "));
}

#[test]
fn the_canonical_layout_recipe_gives_the_protocol_hash() {
    // Section 2's recipe, applied to the code's own canonical text.
    assert_eq!(fnv1a(&canonical_layout()), protocol_hash());
}

/// The line of the `row`-th data row (from 0) of a section, with its `cell` replaced.
fn with_cell(text: &str, section: &Section, row: usize, cell: usize, value: &str) -> String {
    let r = &section.table[2 + row];
    let mut cells = r.cells.clone();
    cells[cell] = value.to_string();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    lines[r.line - 1] = join_cells(&cells);
    lines.join("\n")
}

#[test]
fn the_check_catches_a_changed_offset_meaning_hash_or_section() {
    // So that the main test cannot pass vacuously: each edit of a correct spec must be reported,
    // naming the section and the row.
    let text = spec_text();
    let spec = parse(&text);
    let header = spec.types.iter().find(|s| s.name == "SnapshotHeader").expect("a SnapshotHeader section");
    let acks = spec.enums.iter().find(|s| s.name == "AckStatus").expect("an AckStatus section");
    let has = |errors: &[String], parts: &[&str]| errors.iter().any(|e| parts.iter().all(|p| e.contains(p)));

    let offset = header.table[2 + 2].cells[0].parse::<usize>().expect("an offset") + 8;
    let errors = check(&with_cell(&text, header, 2, 0, &offset.to_string()));
    assert!(has(&errors, &["type `SnapshotHeader`", "row 3", "update PROTOCOL.md"]), "{errors:#?}");

    let errors = check(&with_cell(&text, header, 0, 3, "u64"));
    assert!(has(&errors, &["type `SnapshotHeader`", "row 1", "update PROTOCOL.md"]), "{errors:#?}");

    let errors = check(&with_cell(&text, acks, 3, 2, "|u| is too large"));
    assert!(has(&errors, &["enum `AckStatus`", "row 4", "update PROTOCOL.md"]), "{errors:#?}");

    let errors = check(&with_cell(&text, acks, 9, 0, "10"));
    assert!(has(&errors, &["enum `AckStatus`", "row 10"]), "{errors:#?}");

    let stated = format!("protocol_hash `0x{:016x}`", protocol_hash());
    let errors = check(&text.replacen(&stated, "protocol_hash `0x0000000000000001`", 1));
    assert!(has(&errors, &["protocol_hash 0x0000000000000001", "update PROTOCOL.md"]), "{errors:#?}");

    let errors = check(&text.replacen("### enum `Flag` (u32)", "### enum `Flags` (u32)", 1));
    assert!(has(&errors, &["no section ### enum `Flag`"]), "{errors:#?}");

    let errors = check("");
    assert!(has(&errors, &["parsed only 0 type sections"]), "{errors:#?}");
}
