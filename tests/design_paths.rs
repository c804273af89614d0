//! DESIGN.md matches the tree: every path its folder layout lists, and every repository path it quotes in
//! backticks, exists; and every folder that holds a source file (`.rs` under `crates/` and `tests/`, `.py` and
//! `.sh` under `tools/`, `.toml` under `configs/`) is in the layout.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;

mod support;
use support::repo_root;

/// `a/{x,y}.rs` → `a/x.rs`, `a/y.rs` (one brace group, as the layout writes them).
fn expand(item: &str) -> Vec<String> {
    match (item.find('{'), item.find('}')) {
        (Some(open), Some(close)) if open < close => item[open + 1..close]
            .split(',')
            .map(|name| format!("{}{}{}", &item[..open], name, &item[close + 1..]))
            .collect(),
        _ => vec![item.to_string()],
    }
}

/// Drops the parenthesised comments of a layout line.
fn without_comments(line: &str) -> String {
    let mut out = String::new();
    let mut depth = 0usize;
    for c in line.chars() {
        match c {
            '(' => depth += 1,
            ')' => depth = depth.saturating_sub(1),
            _ if depth == 0 => out.push(c),
            _ => {}
        }
    }
    out
}

/// The paths of the "Folder layout" block: a line that starts at the left margin starts a base folder
/// (`crates/X/src/`, `tests/`, `tools/`, …; indented lines continue it), items are separated by ` · `.
fn layout_paths(design: &str) -> Vec<String> {
    let start = design.find("### Folder layout").expect("DESIGN.md has a \"Folder layout\" section");
    let block = &design[start..];
    let open = block.find("```\n").expect("the layout is a code block") + 4;
    let close = open + block[open..].find("```").expect("the layout's code block ends");
    let mut base = String::new();
    let mut paths = Vec::new();
    for line in block[open..close].lines() {
        let mut rest = line;
        if !line.starts_with(char::is_whitespace) && !line.is_empty() {
            let end = rest.find(char::is_whitespace).unwrap_or(rest.len());
            base = rest[..end].to_string();
            assert!(base.ends_with('/'), "layout line {line:?} starts with {base:?}, not a folder");
            paths.push(base.clone());
            rest = &rest[end..];
        }
        for item in without_comments(rest).split('·') {
            let item = item.trim().trim_matches('`');
            if item.is_empty() {
                continue;
            }
            assert!(!base.is_empty(), "layout item {item:?} before any base folder line");
            paths.extend(expand(item).into_iter().map(|p| format!("{base}{p}")));
        }
    }
    paths
}

/// The folders the layout names: each base folder, each folder item (`name/`), and the folder of each file it
/// lists.
fn named_folders(layout: &[String]) -> BTreeSet<String> {
    layout
        .iter()
        .map(|p| if p.ends_with('/') { p.clone() } else { p[..p.rfind('/').map_or(0, |i| i + 1)].to_string() })
        .collect()
}

/// Whether the layout must name the folder of `path` (relative to the repository root, `/`-separated).
fn is_source(path: &str) -> bool {
    let under = |dir: &str, exts: &[&str]| path.starts_with(dir) && exts.iter().any(|e| path.ends_with(e));
    under("crates/", &[".rs"])
        || under("tests/", &[".rs"])
        || under("tools/", &[".py", ".sh"])
        || under("configs/", &[".toml"])
}

/// The repository's files, relative to `root`: what git tracks (so a local scratch file that was never added
/// does not count), or, without git, every file under the folders `is_source` looks at (build folders and hidden
/// ones skipped).
fn repository_files(root: &Path) -> Vec<String> {
    let git = Command::new("git").arg("-C").arg(root).args(["ls-files", "-z", "--cached"]).output();
    if let Ok(out) = git
        && out.status.success()
    {
        return String::from_utf8_lossy(&out.stdout)
            .split('\0')
            .filter(|p| !p.is_empty() && root.join(p).is_file())
            .map(str::to_string)
            .collect();
    }
    let mut files = Vec::new();
    let mut dirs: Vec<PathBuf> = ["crates", "tests", "tools", "configs"].iter().map(|d| root.join(d)).collect();
    while let Some(dir) = dirs.pop() {
        let Ok(entries) = std::fs::read_dir(&dir) else { continue };
        for entry in entries.flatten() {
            let path = entry.path();
            let name = entry.file_name().to_string_lossy().into_owned();
            if path.is_dir() {
                if !name.starts_with('.') && name != "target" {
                    dirs.push(path);
                }
            } else if let Ok(rel) = path.strip_prefix(root) {
                files.push(rel.components().map(|c| c.as_os_str().to_string_lossy()).collect::<Vec<_>>().join("/"));
            }
        }
    }
    files
}

/// The source files whose folder the layout does not name, one per folder: `(folder, a file in it)`.
fn unnamed_folders(files: &[String], named: &BTreeSet<String>) -> BTreeMap<String, String> {
    let mut unnamed = BTreeMap::new();
    for file in files.iter().filter(|f| is_source(f)) {
        let folder = &file[..file.rfind('/').map_or(0, |i| i + 1)];
        if !named.contains(folder) {
            unnamed.entry(folder.to_string()).or_insert_with(|| file.clone());
        }
    }
    unnamed
}

/// Backticked repository paths under crates/, configs/, tests/, tools/ or docs/; a quoted pattern (`{a,b}`, `<name>`,
/// `*`, `$VAR`) or a command with spaces is not a path and is left out.
fn quoted_paths(design: &str) -> Vec<String> {
    design
        .split('`')
        .skip(1)
        .step_by(2)
        .filter(|q| ["crates/", "configs/", "tests/", "tools/", "docs/"].iter().any(|p| q.starts_with(p)))
        .filter(|q| !q.contains(['{', '<', '*', ' ', '$']))
        .map(str::to_string)
        .collect()
}

#[test]
fn every_path_design_md_names_exists() {
    let root = repo_root();
    let design = std::fs::read_to_string(root.join("DESIGN.md")).expect("DESIGN.md at the repository root");
    let layout = layout_paths(&design);
    assert!(layout.len() > 50, "the layout parser found only {} paths", layout.len());
    let missing: Vec<String> =
        layout.iter().chain(&quoted_paths(&design)).filter(|p| !root.join(p).exists()).cloned().collect();
    assert!(missing.is_empty(), "DESIGN.md names paths that do not exist: {missing:?}");
}

#[test]
fn every_folder_with_source_files_is_in_the_layout() {
    let root = repo_root();
    let design = std::fs::read_to_string(root.join("DESIGN.md")).expect("DESIGN.md at the repository root");
    let files = repository_files(&root);
    assert!(files.iter().filter(|f| is_source(f)).count() > 100, "found only {} source files", files.len());
    let unnamed = unnamed_folders(&files, &named_folders(&layout_paths(&design)));
    assert!(
        unnamed.is_empty(),
        "folders with source files that DESIGN.md's \"Folder layout\" does not name (folder: a file in it): {unnamed:#?}"
    );
}

#[test]
fn the_layout_parser_reads_braces_and_comments() {
    assert_eq!(expand("losses/{a,b}.rs"), ["losses/a.rs", "losses/b.rs"]);
    assert_eq!(without_comments("run.rs (the loop) · x.rs"), "run.rs  · x.rs");
    let design = "### Folder layout\n```\ncrates/x/src/   a.rs (say) · b/{c,d}.rs ·\n                e/\ntools/          t.py\n```\n";
    let layout = layout_paths(design);
    assert_eq!(
        layout,
        [
            "crates/x/src/",
            "crates/x/src/a.rs",
            "crates/x/src/b/c.rs",
            "crates/x/src/b/d.rs",
            "crates/x/src/e/",
            "tools/",
            "tools/t.py"
        ]
    );
    let named = named_folders(&layout);
    assert_eq!(named, ["crates/x/src/", "crates/x/src/b/", "crates/x/src/e/", "tools/"].map(String::from).into());
    let files =
        ["crates/x/src/e/f.rs", "crates/x/src/g/h.rs", "crates/x/src/g/i.rs", "crates/x/README.md", "tools/u.sh"]
            .map(String::from);
    assert_eq!(
        unnamed_folders(&files, &named),
        BTreeMap::from([("crates/x/src/g/".to_string(), "crates/x/src/g/h.rs".to_string())])
    );
}
