//! Every relative link of the README, the book (`docs/src/`) and the reports (`deploy/reports/`,
//! `results/`) points at a file that exists, and a `#anchor` at a heading of its page. No
//! network: links with a scheme (`https:`, `mailto:`) are not followed.

use std::collections::BTreeSet;
use std::path::{Component, Path, PathBuf};

/// The markdown the check reads, relative to the workspace root: files, or folders searched
/// for `*.md` below them.
const CHECKED: &[&str] = &["README.md", "docs/src", "deploy/reports", "results"];

fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("the tests crate sits in the workspace root").to_path_buf()
}

fn markdown_files(path: &Path, out: &mut Vec<PathBuf>) {
    if path.is_dir() {
        let mut entries: Vec<PathBuf> = std::fs::read_dir(path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display())).map(|e| e.expect("a folder entry").path()).collect();
        entries.sort();
        for entry in entries {
            markdown_files(&entry, out);
        }
    } else if path.extension().is_some_and(|e| e == "md") {
        out.push(path.to_path_buf());
    }
}

/// The markdown's lines outside fenced code blocks, with inline code spans blanked out.
fn prose_lines(text: &str) -> Vec<String> {
    let mut in_fence = false;
    let mut lines = Vec::new();
    for line in text.lines() {
        if line.trim_start().starts_with("```") {
            in_fence = !in_fence;
            continue;
        }
        if in_fence || (line.starts_with("    ") && !line.trim_start().starts_with(['-', '*', '|'])) {
            continue;
        }
        let mut prose = String::with_capacity(line.len());
        let mut in_code = false;
        for c in line.chars() {
            if c == '`' {
                in_code = !in_code;
            }
            prose.push(if in_code { ' ' } else { c });
        }
        lines.push(prose);
    }
    lines
}

/// The destinations of the inline links and images (`[text](dest)`, `![alt](dest "title")`) and
/// the link reference definitions (`[name]: dest`) of `text`.
fn link_destinations(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    for line in prose_lines(text) {
        let trimmed = line.trim_start();
        if let Some(rest) = trimmed.strip_prefix('[')
            && let Some((_, dest)) = rest.split_once("]: ")
        {
            out.push(dest.split_whitespace().next().unwrap_or_default().to_string());
            continue;
        }
        let mut rest = line.as_str();
        while let Some(at) = rest.find("](") {
            let after = &rest[at + 2..];
            let end = after.find(')').unwrap_or(after.len());
            let dest = after[..end].split_whitespace().next().unwrap_or_default();
            out.push(dest.trim_start_matches('<').trim_end_matches('>').to_string());
            rest = &after[end..];
        }
    }
    out
}

/// The anchor mdBook gives a heading: lower case, spaces as `-`, only letters, digits, `-`
/// and `_` kept.
fn heading_anchor(heading: &str) -> String {
    heading
        .chars()
        .filter_map(|c| match c {
            ' ' => Some('-'),
            c if c.is_alphanumeric() || c == '-' || c == '_' => Some(c.to_ascii_lowercase()),
            _ => None,
        })
        .collect()
}

/// The anchors of a page's headings (`#`-style), code spans kept as their text.
fn anchors(text: &str) -> BTreeSet<String> {
    let mut in_fence = false;
    let mut out = BTreeSet::new();
    for line in text.lines() {
        if line.trim_start().starts_with("```") {
            in_fence = !in_fence;
        } else if !in_fence && let Some(heading) = line.strip_prefix('#') {
            out.insert(heading_anchor(heading.trim_start_matches('#').trim()));
        }
    }
    out
}

/// `path` with `.` and `..` resolved without touching the file system.
fn normalize(path: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for part in path.components() {
        match part {
            Component::ParentDir => {
                out.pop();
            }
            Component::CurDir => {}
            other => out.push(other),
        }
    }
    out
}

/// Why `dest`, a link in the file `from`, is broken; None when it resolves.
fn broken(from: &Path, dest: &str) -> Option<String> {
    if dest.is_empty() {
        return Some("an empty link".into());
    }
    if dest.contains("://") || dest.starts_with("mailto:") {
        return None;
    }
    let (file, anchor) = match dest.split_once('#') {
        Some((file, anchor)) => (file, Some(anchor)),
        None => (dest, None),
    };
    let target = if file.is_empty() { from.to_path_buf() } else { normalize(&from.parent().expect("a file has a folder").join(file)) };
    if !target.exists() {
        return Some(format!("{} does not exist", target.display()));
    }
    let anchor = anchor.filter(|a| !a.is_empty())?;
    if target.extension().is_none_or(|e| e != "md") {
        return None;
    }
    let text = std::fs::read_to_string(&target).ok()?;
    (!anchors(&text).contains(anchor)).then(|| format!("{} has no heading #{anchor}", target.display()))
}

#[test]
fn every_relative_link_of_the_docs_resolves() {
    let root = workspace_root();
    let mut files = Vec::new();
    for checked in CHECKED {
        markdown_files(&root.join(checked), &mut files);
    }
    assert!(files.iter().any(|f| f.ends_with("docs/src/SUMMARY.md")), "the book's SUMMARY.md was not found under {}", root.display());
    let mut failures = Vec::new();
    for file in &files {
        let text = std::fs::read_to_string(file).unwrap_or_else(|e| panic!("reading {}: {e}", file.display()));
        for dest in link_destinations(&text) {
            if let Some(why) = broken(file, &dest) {
                failures.push(format!("{}: ({dest}): {why}", file.strip_prefix(&root).unwrap_or(file).display()));
            }
        }
    }
    assert!(failures.is_empty(), "{} broken links:\n{}", failures.len(), failures.join("\n"));
}

#[test]
fn links_are_found_in_prose_and_not_in_code() {
    let text = "See [a](a.md) and ![b](img/b.png \"title\"), `[c](not-a-link.md)`.\n\n```\n[d](in-a-fence.md)\n```\n[e]: ref.md\n";
    assert_eq!(link_destinations(text), ["a.md", "img/b.png", "ref.md"]);
}

#[test]
fn anchors_follow_mdbook_headings() {
    assert_eq!(heading_anchor("Faults and recovery"), "faults-and-recovery");
    assert_eq!(heading_anchor("`[run]`"), "run");
    assert_eq!(heading_anchor("What a run leaves (its run dir)"), "what-a-run-leaves-its-run-dir");
    let page = "# Title\n```\n# not a heading\n```\n## Second one\n";
    assert_eq!(anchors(page), BTreeSet::from(["title".to_string(), "second-one".to_string()]));
}

#[test]
fn a_missing_file_or_heading_is_reported() {
    let root = workspace_root();
    let readme = root.join("README.md");
    assert_eq!(broken(&readme, "docs/src/SUMMARY.md"), None);
    assert!(broken(&readme, "docs/src/no-such-page.md").is_some_and(|why| why.contains("does not exist")));
    assert!(broken(&readme, "#no-such-heading").is_some_and(|why| why.contains("no heading")));
    assert_eq!(broken(&readme, "https://example.org/missing"), None);
}
