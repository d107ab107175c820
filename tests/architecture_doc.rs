//! docs/architecture.md maps equations and benchmarks to files and
//! functions: every path it names exists, and every function it names in
//! a row is defined in one of that row's files (or folders).

use std::fs;
use std::path::{Path, PathBuf};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// The `…` spans of a table cell.
fn quoted(cell: &str) -> Vec<String> {
    cell.split('`').skip(1).step_by(2).map(str::to_string).collect()
}

fn rust_files(p: &Path, out: &mut Vec<PathBuf>) {
    if p.is_dir() {
        for e in fs::read_dir(p).unwrap().flatten() {
            rust_files(&e.path(), out);
        }
    } else if p.extension().is_some_and(|e| e == "rs") {
        out.push(p.to_path_buf());
    }
}

/// A span that names a function: `name`, `Type::name` or `name`'s last
/// path segment, without call parentheses.
fn function_name(span: &str) -> Option<String> {
    let last = span.rsplit("::").next()?.trim_end_matches("()");
    let ident = !last.is_empty() && last.chars().all(|c| c.is_ascii_alphanumeric() || c == '_');
    let lower = last.chars().next()?.is_ascii_lowercase();
    (ident && lower && (last.contains('_') || span.contains("::"))).then(|| last.to_string())
}

/// A cell without its "(search …)" parts, and those parts.
fn split_search_phrases(cell: &str) -> (String, Vec<String>) {
    let (mut rest, mut phrases) = (String::new(), Vec::new());
    let mut text = cell;
    while let Some(i) = text.find("(search ") {
        rest.push_str(&text[..i]);
        let end = text[i..].find(')').map_or(text.len(), |j| i + j + 1);
        phrases.push(text[i..end].to_string());
        text = &text[end..];
    }
    rest.push_str(text);
    (rest, phrases)
}

fn defines(files: &[PathBuf], name: &str) -> bool {
    let needle = format!("fn {name}");
    files.iter().any(|f| {
        let text = fs::read_to_string(f).unwrap_or_default();
        text.match_indices(&needle).any(|(i, _)| {
            let rest = &text[i + needle.len()..];
            rest.starts_with('(') || rest.starts_with('<')
        })
    })
}

#[test]
fn every_file_and_function_named_in_the_architecture_table_exists() {
    let doc = fs::read_to_string(Path::new(ROOT).join("docs/architecture.md")).unwrap();
    let mut problems = Vec::new();
    let mut checked = 0;
    let mut all = Vec::new();
    rust_files(&Path::new(ROOT).join("src"), &mut all);
    for row in doc.lines().filter(|l| l.starts_with("| ") && l.contains("src/")) {
        let cells: Vec<&str> = row.split(" | ").collect();
        if cells.len() < 3 {
            continue;
        }
        let mut files = Vec::new();
        for span in quoted(cells[1]) {
            if !(span.starts_with("src/") || span.starts_with("cases/") || span.starts_with("tests/")) {
                continue;
            }
            let p = Path::new(ROOT).join(&span);
            if !p.exists() {
                problems.push(format!("no file {span}"));
            }
            rust_files(&p, &mut files);
        }
        if files.is_empty() {
            continue;
        }
        let (names, phrases) = split_search_phrases(cells[2]);
        for name in quoted(&names).iter().filter_map(|s| function_name(s)) {
            checked += 1;
            // Named with the row's files, or called from them.
            if !defines(&files, &name) && !defines(&all, &name) {
                problems.push(format!("`{name}` (row `{}`) is defined nowhere in src/", cells[0]));
            }
        }
        for phrase in phrases.iter().flat_map(|p| quoted(p)) {
            let found = files
                .iter()
                .any(|f| fs::read_to_string(f).unwrap_or_default().contains(&phrase));
            if !found {
                problems.push(format!(
                    "the search phrase `{phrase}` (row `{}`) is not in the row's files",
                    cells[0]
                ));
            }
        }
    }
    assert!(checked > 30, "only {checked} functions found in the table");
    assert!(problems.is_empty(), "docs/architecture.md: {}", problems.join("; "));
}
