//! DESIGN.md matches the tree: every path its folder layout lists, and every repository path it quotes in
//! backticks, exists.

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

/// The paths of the "Folder layout" block: `crates/X/src/` starts a crate's lines, items are separated by ` · `.
fn layout_paths(design: &str) -> Vec<String> {
    let start = design.find("### Folder layout").expect("DESIGN.md has a \"Folder layout\" section");
    let block = &design[start..];
    let open = block.find("```\n").expect("the layout is a code block") + 4;
    let close = open + block[open..].find("```").expect("the layout's code block ends");
    let mut base = String::new();
    let mut paths = Vec::new();
    for line in block[open..close].lines() {
        let mut rest = line.trim_start();
        if rest.starts_with("crates/") {
            let end = rest.find(char::is_whitespace).unwrap_or(rest.len());
            base = rest[..end].to_string();
            paths.push(base.clone());
            rest = &rest[end..];
        }
        for item in without_comments(rest).split('·') {
            let item = item.trim().trim_matches('`');
            if item.is_empty() {
                continue;
            }
            assert!(!base.is_empty(), "layout item {item:?} before any crates/<crate>/src/ line");
            paths.extend(expand(item).into_iter().map(|p| format!("{base}{p}")));
        }
    }
    paths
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
fn the_layout_parser_reads_braces_and_comments() {
    assert_eq!(expand("losses/{a,b}.rs"), ["losses/a.rs", "losses/b.rs"]);
    assert_eq!(without_comments("run.rs (the loop) · x.rs"), "run.rs  · x.rs");
    let design = "### Folder layout\n```\ncrates/x/src/   a.rs (say) · b/{c,d}.rs ·\n                e/\n```\n";
    assert_eq!(
        layout_paths(design),
        ["crates/x/src/", "crates/x/src/a.rs", "crates/x/src/b/c.rs", "crates/x/src/b/d.rs", "crates/x/src/e/"]
    );
}
