//! Result tables: every evaluation command writes its numbers as JSON and as a Markdown table beside it.

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::error::EvalError;

/// A Markdown table built row by row.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Table {
    /// The column titles.
    pub headers: Vec<String>,
    /// The rows, each a cell per column, already formatted.
    pub rows: Vec<Vec<String>>,
}

impl Table {
    /// An empty table with these column titles.
    pub fn new<S: Into<String>>(headers: impl IntoIterator<Item = S>) -> Self {
        Self { headers: headers.into_iter().map(Into::into).collect(), rows: Vec::new() }
    }

    /// Appends a row of cells.
    pub fn push<S: Into<String>>(&mut self, row: impl IntoIterator<Item = S>) {
        self.rows.push(row.into_iter().map(Into::into).collect());
    }

    /// GitHub-flavoured Markdown: a header row, a rule, the rows; numbers right-aligned by the caller's strings.
    pub fn to_markdown(&self) -> String {
        let mut out = format!("| {} |\n|{}|\n", self.headers.join(" | "), vec!["---"; self.headers.len()].join("|"));
        for row in &self.rows {
            out.push_str(&format!("| {} |\n", row.join(" | ")));
        }
        out
    }
}

/// `v` with `digits` decimals, or `n/a`.
pub fn fmt_opt(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "n/a".to_string(), |v| format!("{v:.digits$}"))
}

/// Writes `value` as pretty JSON to `json` and `table` to the same path with the extension `.md`;
/// returns the Markdown path.
pub fn write_results(json: &Path, value: &impl Serialize, table: &Table) -> Result<PathBuf, EvalError> {
    if let Some(parent) = json.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|e| EvalError::io(parent, e))?;
    }
    let text = serde_json::to_string_pretty(value).map_err(|source| EvalError::Json { path: json.into(), source })?;
    common::atomic::write_file(json, (text + "\n").as_bytes()).map_err(|e| EvalError::io(json, e))?;
    let md = json.with_extension("md");
    common::atomic::write_file(&md, table.to_markdown().as_bytes()).map_err(|e| EvalError::io(&md, e))?;
    Ok(md)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn markdown_layout() {
        let mut t = Table::new(["scan", "acc."]);
        t.push(["scan1", "0.301"]);
        t.push(["mean".to_string(), fmt_opt(None, 3)]);
        assert_eq!(t.to_markdown(), "| scan | acc. |\n|---|---|\n| scan1 | 0.301 |\n| mean | n/a |\n");
        assert_eq!(fmt_opt(Some(0.27149), 3), "0.271");
    }
}
