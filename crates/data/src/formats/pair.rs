//! MVSNet `pair.txt`: the number of reference views, then per reference a line with its id and a line
//! `n  id₁ score₁ … idₙ scoreₙ` (sources by decreasing view-selection score). Tolerated: trailing spaces, CRLF,
//! blank lines, fewer than 10 sources (even none), a view that lists itself (kept here as written;
//! [`PairEntry::sources_without_self`] drops it).

use std::path::Path;

use crate::error::{DataError, Result, read_text, write_bytes};

/// One reference view of a pair file and its scored sources.
#[derive(Clone, Debug, PartialEq)]
pub struct PairEntry {
    /// The reference view id.
    pub ref_view: usize,
    /// (source id, score), as written.
    pub sources: Vec<(usize, f64)>,
}

impl PairEntry {
    /// Source ids in file order, without the reference itself (some pair files list it).
    pub fn sources_without_self(&self) -> Vec<usize> {
        let mut out = Vec::with_capacity(self.sources.len());
        for &(s, _) in &self.sources {
            if s != self.ref_view && !out.contains(&s) {
                out.push(s);
            }
        }
        out
    }
}

/// A whole pair file.
#[derive(Clone, Debug, PartialEq)]
pub struct PairFile {
    /// The references, in file order.
    pub entries: Vec<PairEntry>,
}

impl PairFile {
    /// Every view id the file mentions, sorted, without repeats.
    pub fn views(&self) -> Vec<usize> {
        let mut v: Vec<usize> = self
            .entries
            .iter()
            .flat_map(|e| std::iter::once(e.ref_view).chain(e.sources.iter().map(|s| s.0)))
            .collect();
        v.sort_unstable();
        v.dedup();
        v
    }
}

fn int(token: &str, lineno: usize, what: &str, path: &Path) -> Result<usize> {
    token.parse::<usize>().map_err(|_| {
        DataError::malformed(path, format!("line {lineno}: {what} {token:?} is not a non-negative integer"))
    })
}

/// Parses a pair file's text (`path` names the file in errors).
pub fn parse(text: &str, path: &Path) -> Result<PairFile> {
    let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l.trim())).filter(|(_, l)| !l.is_empty());
    let (n0, first) = lines.next().ok_or_else(|| DataError::malformed(path, "empty pair file"))?;
    let count = int(first, n0, "number of reference views", path)?;
    let mut entries = Vec::with_capacity(count.min(100_000));
    for k in 0..count {
        let (n, l) = lines.next().ok_or_else(|| {
            DataError::malformed(path, format!("declares {count} reference views but ends after {k}"))
        })?;
        let ref_view = int(l, n, "reference view id", path)?;
        let (n, l) = lines.next().ok_or_else(|| {
            DataError::malformed(path, format!("ends before the source line of reference view {ref_view}"))
        })?;
        let tokens: Vec<&str> = l.split_whitespace().collect();
        let num = int(tokens[0], n, "number of sources", path)?;
        if tokens.len() != 1 + 2 * num {
            return Err(DataError::malformed(
                path,
                format!(
                    "line {n}: view {ref_view} declares {num} sources, so 2·{num} values should follow, found {}",
                    tokens.len() - 1
                ),
            ));
        }
        let mut sources = Vec::with_capacity(num);
        for pair in tokens[1..].chunks_exact(2) {
            let id = int(pair[0], n, "source view id", path)?;
            let score = pair[1].parse::<f64>().ok().filter(|v| v.is_finite()).ok_or_else(|| {
                DataError::malformed(path, format!("line {n}: score {:?} is not a finite number", pair[1]))
            })?;
            sources.push((id, score));
        }
        entries.push(PairEntry { ref_view, sources });
    }
    if let Some((n, l)) = lines.next() {
        return Err(DataError::malformed(
            path,
            format!("line {n}: content after the {count} declared reference views: {l:?}"),
        ));
    }
    Ok(PairFile { entries })
}

/// The text of `pair` in MVSNet's layout (one space between values, LF line ends).
pub fn format(pair: &PairFile) -> String {
    let mut s = format!("{}\n", pair.entries.len());
    for e in &pair.entries {
        s += &format!("{}\n{}", e.ref_view, e.sources.len());
        for (id, score) in &e.sources {
            s += &format!(" {id} {score}");
        }
        s += "\n";
    }
    s
}

/// Reads and parses the pair file at `path`.
pub fn read(path: &Path) -> Result<PairFile> {
    parse(&read_text(path)?, path)
}

/// Writes `pair` to `path` ([`format`]), creating the parent folders.
pub fn write(path: &Path, pair: &PairFile) -> Result<()> {
    write_bytes(path, format(pair).as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::fixture;
    use proptest::prelude::*;

    const P: &str = "pair.txt";

    #[test]
    fn dtu_fixture_facts() {
        let path = fixture("dtu/test-cams/pair.txt");
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text.lines().next().unwrap(), "49");
        assert!(text.lines().nth(2).unwrap().ends_with(' '), "trailing spaces");
        let pair = read(&path).unwrap();
        assert_eq!(pair.entries.len(), 49);
        assert!(pair.entries.iter().all(|e| e.sources.len() == 10));
        let e0 = &pair.entries[0];
        assert_eq!(e0.ref_view, 0);
        assert_eq!(e0.sources[..3], [(10, 2346.41), (1, 2036.53), (9, 1243.89)]);
        assert_eq!((0..49).collect::<Vec<_>>(), pair.entries.iter().map(|e| e.ref_view).collect::<Vec<_>>());
        assert_eq!(pair.views(), (0..49).collect::<Vec<_>>());
    }

    #[test]
    fn tolerates_crlf_few_sources_and_self_listing() {
        let text = "3\r\n0\r\n2 1 10.5 0 3.0   \r\n1\r\n0\r\n\r\n2\r\n1 0 1\r\n";
        let pair = parse(text, Path::new(P)).unwrap();
        assert_eq!(pair.entries[0].sources, vec![(1, 10.5), (0, 3.0)]);
        assert_eq!(pair.entries[0].sources_without_self(), vec![1]);
        assert!(pair.entries[1].sources.is_empty());
        assert_eq!(pair.entries[2].sources_without_self(), vec![0]);
    }

    #[test]
    fn malformed_pairs_name_file_line_and_fault() {
        let cases = [
            ("", "empty pair file"),
            ("x\n", "line 1: number of reference views \"x\""),
            ("2\n0\n1 1 2.0\n", "declares 2 reference views but ends after 1"),
            ("1\n0\n", "ends before the source line of reference view 0"),
            ("1\n0\n2 1 2.0\n", "line 3: view 0 declares 2 sources, so 2·2 values should follow, found 2"),
            ("1\n0\n1 a 2.0\n", "source view id \"a\""),
            ("1\n0\n1 1 inf\n", "score \"inf\""),
            ("1\n-1\n0\n", "reference view id \"-1\""),
            ("1\n0\n0\n1\n", "line 4: content after"),
        ];
        for (t, want) in cases {
            let msg = parse(t, Path::new("scan3/pair.txt")).unwrap_err().to_string();
            assert!(msg.starts_with("scan3/pair.txt: ") && msg.contains(want), "{msg} (wanted {want})");
        }
    }

    proptest! {
        #[test]
        fn arbitrary_text_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..300)) {
            let _ = parse(&String::from_utf8_lossy(&bytes), Path::new(P));
        }

        #[test]
        fn numeric_noise_never_panics(vals in proptest::collection::vec(0u32..12, 0..40)) {
            let t: Vec<String> = vals.iter().map(ToString::to_string).collect();
            let _ = parse(&t.join("\n"), Path::new(P));
            let _ = parse(&t.join(" "), Path::new(P));
        }

        #[test]
        fn write_then_read_is_identity(entries in proptest::collection::vec(
            (0usize..1000, proptest::collection::vec((0usize..1000, -1e6f64..1e6), 0..12)), 0..20)
        ) {
            let pair = PairFile { entries: entries.into_iter().map(|(ref_view, sources)| PairEntry { ref_view, sources }).collect() };
            prop_assert_eq!(parse(&format(&pair), Path::new(P)).unwrap(), pair);
        }
    }
}
