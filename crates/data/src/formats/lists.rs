//! Scan and scene lists: one name a line, LF or CRLF, with or without a final newline. Surrounding spaces and
//! blank lines are ignored; an empty list is an error (it would silently train on nothing).

use std::path::Path;

use crate::error::{DataError, Result, read_text, write_bytes};

/// The names of a list's text (`path` names the file in errors); a name with spaces or a path separator is refused.
pub fn parse(text: &str, path: &Path) -> Result<Vec<String>> {
    let names: Vec<String> = text.lines().map(str::trim).filter(|l| !l.is_empty()).map(String::from).collect();
    if names.is_empty() {
        return Err(DataError::EmptyList { path: path.to_path_buf() });
    }
    if let Some(bad) =
        names.iter().find(|n| n.contains(char::is_whitespace) || n.contains('/') || n.contains('\\') || *n == "..")
    {
        return Err(DataError::malformed(path, format!("{bad:?} is not a scan or scene name")));
    }
    Ok(names)
}

/// Reads and parses the list file at `path`.
pub fn read(path: &Path) -> Result<Vec<String>> {
    parse(&read_text(path)?, path)
}

/// Writes one name a line with LF endings.
pub fn write(path: &Path, names: &[String]) -> Result<()> {
    let mut s = names.join("\n");
    s.push('\n');
    write_bytes(path, s.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::fixture;
    use proptest::prelude::*;

    #[test]
    fn dtu_lists_lf_and_crlf_agree() {
        for (name, n) in [("train", 79), ("val", 18), ("test", 22)] {
            let lf_path = fixture(&format!("dtu/lists/{name}.txt"));
            let lf_text = std::fs::read_to_string(&lf_path).unwrap();
            assert!(!lf_text.ends_with('\n') && !lf_text.contains('\r'), "LF, no newline at end of file");
            let lf = read(&lf_path).unwrap();
            let crlf_path = fixture(&format!("dtu/lists-crlf/{name}.txt"));
            assert!(std::fs::read_to_string(&crlf_path).unwrap().contains("\r\n"));
            assert_eq!(lf.len(), n, "{name}");
            assert_eq!(read(&crlf_path).unwrap(), lf, "{name}");
        }
        let trainval = read(&fixture("dtu/lists-crlf/trainval.txt")).unwrap();
        assert_eq!(trainval.len(), 97);
        assert_eq!(read(&fixture("dtu/lists/train.txt")).unwrap()[0], "scan2");
        assert_eq!(read(&fixture("dtu/lists/test.txt")).unwrap()[..3], ["scan1", "scan4", "scan9"]);
    }

    #[test]
    fn blendedmvs_and_tnt_lists() {
        let all = read(&fixture("blendedmvs/lists/BlendedMVS.txt")).unwrap();
        let train = read(&fixture("blendedmvs/lists/BlendedMVS_training.txt")).unwrap();
        let val_path = fixture("blendedmvs/lists/validation_list.txt");
        assert!(std::fs::read_to_string(&val_path).unwrap().contains("\r\n"));
        let val = read(&val_path).unwrap();
        assert_eq!((all.len(), train.len(), val.len()), (113, 106, 7));
        assert!(all.iter().all(|p| p.len() == 24 && p.chars().all(|c| c.is_ascii_hexdigit())));
        // The two official splits partition the full list.
        let mut union: Vec<&String> = train.iter().chain(&val).collect();
        union.sort();
        let mut all_sorted: Vec<&String> = all.iter().collect();
        all_sorted.sort();
        assert_eq!(union, all_sorted);

        for name in ["intermediate", "advanced"] {
            let text = std::fs::read_to_string(fixture(&format!("tanksandtemples/lists/{name}.txt"))).unwrap();
            assert!(text.contains("\r\n"), "{name}: CRLF");
        }
        let inter = read(&fixture("tanksandtemples/lists/intermediate.txt")).unwrap();
        let adv = read(&fixture("tanksandtemples/lists/advanced.txt")).unwrap();
        assert_eq!(inter, ["Family", "Horse", "Francis", "M60", "Panther", "Playground", "Train", "Lighthouse"]);
        assert_eq!(adv, ["Palace", "Auditorium", "Ballroom", "Courtroom", "Museum", "Temple"]);
    }

    #[test]
    fn the_repository_lists_are_the_official_ones() {
        let repo = crate::test_support::manifest_dir().join("../../datasets");
        for (ours, theirs) in [
            ("dtu/lists/train.txt", "dtu/lists/train.txt"),
            ("dtu/lists/val.txt", "dtu/lists/val.txt"),
            ("dtu/lists/test.txt", "dtu/lists/test.txt"),
            ("dtu/lists/trainval.txt", "dtu/lists-crlf/trainval.txt"),
            ("blendedmvs/lists/BlendedMVS.txt", "blendedmvs/lists/BlendedMVS.txt"),
            ("blendedmvs/lists/BlendedMVS_training.txt", "blendedmvs/lists/BlendedMVS_training.txt"),
            ("blendedmvs/lists/validation_list.txt", "blendedmvs/lists/validation_list.txt"),
            ("tanksandtemples/lists/intermediate.txt", "tanksandtemples/lists/intermediate.txt"),
            ("tanksandtemples/lists/advanced.txt", "tanksandtemples/lists/advanced.txt"),
        ] {
            assert_eq!(std::fs::read(repo.join(ours)).unwrap(), std::fs::read(fixture(theirs)).unwrap(), "{ours}");
        }
    }

    #[test]
    fn empty_and_bad_lists_are_errors() {
        for t in ["", "\n", "\r\n  \r\n"] {
            assert!(matches!(parse(t, Path::new("l.txt")), Err(DataError::EmptyList { .. })));
        }
        assert_eq!(parse("", Path::new("lists/x.txt")).unwrap_err().to_string(), "lists/x.txt: the list is empty");
        assert!(parse("scan1 scan2\n", Path::new("l.txt")).unwrap_err().to_string().contains("not a scan"));
        assert!(parse("../etc\n", Path::new("l.txt")).is_err());
    }

    proptest! {
        #[test]
        fn arbitrary_text_never_panics(s in ".{0,200}") {
            let _ = parse(&s, Path::new("l.txt"));
        }

        #[test]
        fn write_then_read_is_identity(names in proptest::collection::vec("[A-Za-z0-9_]{1,12}", 1..20)) {
            let dir = crate::test_support::TempDir::new("lists");
            let path = dir.path().join("l.txt");
            write(&path, &names).unwrap();
            prop_assert_eq!(read(&path).unwrap(), names);
        }
    }
}
