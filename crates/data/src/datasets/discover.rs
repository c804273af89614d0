//! Finding the scans under a dataset root when no list is given.

use std::path::Path;

use crate::error::{DataError, Result};

/// Sorts names like `scan2 < scan10` (by the trailing number when the prefixes agree).
pub(crate) fn natural_sort(names: &mut [String]) {
    fn key(s: &str) -> (String, u64, String) {
        let digits = s.trim_start_matches(|c: char| !c.is_ascii_digit());
        let prefix = &s[..s.len() - digits.len()];
        let n: String = digits.chars().take_while(char::is_ascii_digit).collect();
        (prefix.to_string(), n.parse().unwrap_or(0), s.to_string())
    }
    names.sort_by_cached_key(|s| key(s));
}

/// Sub-folders of `dir` for which `keep` holds, by natural order.
pub(crate) fn subfolders(dir: &Path, keep: impl Fn(&Path) -> bool) -> Result<Vec<String>> {
    let rd = std::fs::read_dir(dir).map_err(|e| DataError::io(dir, e))?;
    let mut out = Vec::new();
    for entry in rd {
        let entry = entry.map_err(|e| DataError::io(dir, e))?;
        let path = entry.path();
        if path.is_dir()
            && keep(&path)
            && let Some(name) = path.file_name().and_then(|n| n.to_str())
        {
            out.push(name.to_string());
        }
    }
    natural_sort(&mut out);
    Ok(out)
}
