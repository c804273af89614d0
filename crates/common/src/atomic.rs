//! Outputs that are either complete or absent.
//!
//! Files: every file is written under a temporary name in its own folder (`.NAME.tmp-PID`), flushed to disk and
//! renamed over its final name; a write that fails (a full disk, a read-only folder) removes the temporary file, so
//! a half-written file never stays behind under the final name and a previous file of that name is left as it was.
//!
//! Folders: a folder written completely under a temporary name beside its final one is moved into place by
//! [`replace_dir`], which sets a previous folder of that name aside first and puts it back if the move fails (the
//! trainer's checkpoints, `m2depth import-colmap`'s scene).
//!
//! Fault injection for tests: with `M2DEPTH_FAIL_WRITES=PATTERN[=enospc|eacces][,PATTERN…]` in the environment,
//! every write of a file whose final path contains `PATTERN` fails like a full disk (`ENOSPC`, the default) or
//! a refused write (`EACCES`) once its bytes are in the temporary file, through the same code path a real failure takes. The
//! trainer's checkpoint and TensorBoard writers consult the same hook ([`injected_failure`]). Tests run as root,
//! where a read-only folder does not refuse writes, hence the hook.

use std::fs::{self, File};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};

/// The environment variable of the fault-injection hook.
pub const FAIL_WRITES_ENV: &str = "M2DEPTH_FAIL_WRITES";

/// The error the hook injects for a write to `path`, when `M2DEPTH_FAIL_WRITES` names it.
pub fn injected_failure(path: &Path) -> Option<io::Error> {
    failure_in_spec(&std::env::var(FAIL_WRITES_ENV).ok()?, path)
}

/// The error that the hook specification `spec` (the variable's value) injects for a write to `path`.
pub fn failure_in_spec(spec: &str, path: &Path) -> Option<io::Error> {
    let text = path.to_string_lossy();
    spec.split(',').filter(|s| !s.is_empty()).find_map(|item| {
        let (pattern, kind) = item.rsplit_once('=').unwrap_or((item, "enospc"));
        if pattern.is_empty() || !text.contains(pattern) {
            return None;
        }
        // Linux errno values: ENOSPC 28, EACCES 13.
        Some(io::Error::from_raw_os_error(if kind.eq_ignore_ascii_case("eacces") { 13 } else { 28 }))
    })
}

/// The temporary name a file is written under before it is renamed to `path` (same folder, hidden).
pub fn temp_path(path: &Path) -> PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(format!(".{name}.tmp-{}", std::process::id()))
}

/// Writes `bytes` to `path` atomically (temporary file, `fsync`, rename), creating the parent folder. On failure
/// no temporary file is left and a previous file under `path` is untouched.
pub fn write_file(path: &Path, bytes: &[u8]) -> io::Result<()> {
    write_with(path, |w| w.write_all(bytes))
}

/// [`write_file`] for content produced by `fill`, streamed through a buffer into the temporary file.
pub fn write_with(path: &Path, fill: impl FnOnce(&mut dyn Write) -> io::Result<()>) -> io::Result<()> {
    write_with_fault(path, injected_failure(path), fill)
}

fn write_with_fault(
    path: &Path,
    fault: Option<io::Error>,
    fill: impl FnOnce(&mut dyn Write) -> io::Result<()>,
) -> io::Result<()> {
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        fs::create_dir_all(parent)?;
    }
    let tmp = temp_path(path);
    let result = (|| {
        let mut w = BufWriter::new(File::create(&tmp)?);
        fill(&mut w)?;
        w.flush()?;
        if let Some(e) = fault {
            // The bytes are in the temporary file, as when a disk fills up at the end of a write.
            return Err(e);
        }
        let file = w.into_inner().map_err(io::IntoInnerError::into_error)?;
        file.sync_all()?;
        drop(file);
        fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    } else if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        // The rename itself reaches the disk with the folder.
        if let Ok(dir) = File::open(parent) {
            let _ = dir.sync_all();
        }
    }
    result
}

/// A step of [`replace_dir`] failed: `path` is the folder it was renaming or removing.
#[derive(Debug, thiserror::Error)]
#[error("{}: {source}", path.display())]
pub struct ReplaceDirError {
    /// The folder the failed step acted on (the final folder for a rename, the set-aside one for its removal).
    pub path: PathBuf,
    /// The operating system's error.
    pub source: io::Error,
}

/// The name a previous folder `dest` is kept under while [`replace_dir`] moves its replacement in (same parent,
/// hidden: `.NAME.old-PID`).
pub fn aside_path(dest: &Path) -> PathBuf {
    let name = dest.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    dest.with_file_name(format!(".{name}.old-{}", std::process::id()))
}

/// Moves the complete folder `tmp` (written beside `dest`, in the same parent) to `dest`. A folder already at
/// `dest` is first renamed to [`aside_path`]`(dest)`, then removed once `tmp` is in place; if moving `tmp` in
/// fails, the previous folder is renamed back, so `dest` is always either the previous folder or the complete new
/// one. Whether `dest` may be replaced at all is the caller's decision. `tmp` is left where it is on failure (the
/// caller removes it or leaves it to its own clean-up). The parent folder is synced after the move, so that the
/// rename reaches the disk.
pub fn replace_dir(tmp: &Path, dest: &Path) -> Result<(), ReplaceDirError> {
    let failed = |path: &Path| {
        let path = path.to_path_buf();
        move |source| ReplaceDirError { path, source }
    };
    let old = aside_path(dest);
    let had_old = dest.exists();
    if had_old {
        fs::rename(dest, &old).map_err(failed(dest))?;
    }
    if let Err(e) = fs::rename(tmp, dest) {
        if had_old {
            let _ = fs::rename(&old, dest);
        }
        return Err(failed(dest)(e));
    }
    if had_old {
        fs::remove_dir_all(&old).map_err(failed(&old))?;
    }
    if let Some(parent) = dest.parent().filter(|p| !p.as_os_str().is_empty())
        && let Ok(dir) = File::open(parent)
    {
        let _ = dir.sync_all();
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("m2depth-atomic-{tag}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&d);
        fs::create_dir_all(&d).unwrap();
        d
    }

    fn write_with_spec(path: &Path, bytes: &[u8], spec: &str) -> io::Result<()> {
        write_with_fault(path, failure_in_spec(spec, path), |w| w.write_all(bytes))
    }

    #[test]
    fn the_spec_names_patterns_and_kinds() {
        let p = Path::new("/runs/a/checkpoints/.step-1.tmp-9/model.bpk");
        assert_eq!(failure_in_spec("model.bpk", p).unwrap().raw_os_error(), Some(28));
        assert_eq!(failure_in_spec("x,checkpoints=eacces", p).unwrap().raw_os_error(), Some(13));
        assert!(failure_in_spec("optimizer.bpk", p).is_none());
        assert!(failure_in_spec("", p).is_none());
    }

    #[test]
    fn a_failed_write_keeps_the_old_file_and_leaves_no_temporary() {
        let d = dir("fail");
        let path = d.join("out.bin");
        write_file(&path, b"previous").unwrap();
        assert_eq!(fs::read(&path).unwrap(), b"previous");
        // (`std::env::set_var` needs `unsafe` in edition 2024, which the workspace forbids: the specification is
        // passed in; the binaries' tests set the variable on the child process.)
        let pattern = format!("m2depth-atomic-fail-{}", std::process::id());
        let err = write_with_spec(&path, b"new contents that fail", &format!("{pattern}=enospc")).unwrap_err();
        assert_eq!(err.raw_os_error(), Some(28));
        assert_eq!(fs::read(&path).unwrap(), b"previous", "the old file is intact");
        let names: Vec<String> =
            fs::read_dir(&d).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
        assert_eq!(names, vec!["out.bin".to_string()], "no temporary file left");
        let err = write_with_spec(&d.join("new.bin"), b"abc", &format!("{pattern}=eacces")).unwrap_err();
        assert_eq!(err.raw_os_error(), Some(13));
        assert!(!d.join("new.bin").exists());
        fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn replace_dir_moves_a_folder_in_and_replaces_the_previous_one() {
        let d = dir("replace");
        let (tmp, dest) = (d.join(".scene.tmp"), d.join("scene"));
        fs::create_dir_all(&tmp).unwrap();
        fs::write(tmp.join("a"), b"first").unwrap();
        replace_dir(&tmp, &dest).unwrap();
        assert_eq!(fs::read(dest.join("a")).unwrap(), b"first");
        fs::create_dir_all(&tmp).unwrap();
        fs::write(tmp.join("b"), b"second").unwrap();
        replace_dir(&tmp, &dest).unwrap();
        assert!(!dest.join("a").exists(), "the previous folder's files are gone");
        assert_eq!(fs::read(dest.join("b")).unwrap(), b"second");
        let names: Vec<String> =
            fs::read_dir(&d).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
        assert_eq!(names, vec!["scene".to_string()], "neither the temporary nor the set-aside folder is left");
        fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_failed_replace_dir_puts_the_previous_folder_back() {
        let d = dir("replace-fail");
        let dest = d.join("scene");
        fs::create_dir_all(&dest).unwrap();
        fs::write(dest.join("a"), b"previous").unwrap();
        // No folder to move in: the rename fails after the previous folder was set aside.
        let err = replace_dir(&d.join(".missing.tmp"), &dest).unwrap_err();
        assert_eq!(err.path, dest);
        assert_eq!(err.source.kind(), io::ErrorKind::NotFound);
        assert_eq!(fs::read(dest.join("a")).unwrap(), b"previous", "the previous folder is back");
        assert!(!aside_path(&dest).exists());
        fs::remove_dir_all(&d).unwrap();
    }
}
