//! One trainer per run directory: `RUN_DIR/trainer.lock` holds the holder's PID, host and process start time.
//!
//! The lock file is created with its content in one step (written to a temporary file, then hard-linked to the
//! lock's name, which fails when a lock exists). A second trainer finds the lock and refuses, naming the PID and
//! host. A lock whose holder is gone — same host, and no process with that PID, or a process with that PID that
//! started at another time (the PID was reused) — is stale: it is taken over with a message. A lock of another
//! host cannot be checked from here and is never taken over; the message says to delete it if no trainer runs
//! there. The lock is removed when the trainer ends (also on errors); after a SIGKILL it stays and is stale.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::TrainerError;

/// The lock's file name in the run directory.
pub const LOCK_FILE: &str = "trainer.lock";

/// What a lock file holds.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct LockInfo {
    /// The holder's process id.
    pub pid: u32,
    /// The holder's host name.
    pub host: String,
    /// The holder's start time in clock ticks after boot (`/proc/PID/stat` field 22), where readable: tells a
    /// reused PID from the holder.
    pub start_ticks: Option<u64>,
    /// When the lock was taken (seconds since 1970).
    pub since_unix: u64,
}

/// This machine's host name.
pub fn host_name() -> String {
    ["/proc/sys/kernel/hostname", "/etc/hostname"]
        .iter()
        .find_map(|p| fs::read_to_string(p).ok().map(|h| h.trim().to_string()).filter(|h| !h.is_empty()))
        .unwrap_or_else(|| "localhost".into())
}

/// The start time of process `pid` in clock ticks after boot; `None` when there is no such process (or no
/// `/proc`).
pub fn process_start_ticks(pid: u32) -> Option<u64> {
    let stat = fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name (field 2) is in parentheses and may hold spaces: count fields after its `)`.
    let rest = &stat[stat.rfind(')')? + 1..];
    rest.split_whitespace().nth(19)?.parse().ok()
}

impl LockInfo {
    /// This process's lock.
    pub fn current() -> Self {
        let pid = std::process::id();
        let since_unix =
            std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
        Self { pid, host: host_name(), start_ticks: process_start_ticks(pid), since_unix }
    }

    /// Whether the holder is known to be gone (see the module notes); `Some(reason)` when stale.
    pub fn stale(&self) -> Option<String> {
        if self.host != host_name() {
            return None;
        }
        if !Path::new("/proc/self").exists() {
            // No way to look processes up here: never take a lock over.
            return None;
        }
        match (process_start_ticks(self.pid), self.start_ticks) {
            (None, _) => Some(format!("no process {} runs on {}", self.pid, self.host)),
            (Some(now), Some(then)) if now != then => Some(format!(
                "process {} on {} started after the lock was taken (its PID was reused)",
                self.pid, self.host
            )),
            _ => None,
        }
    }
}

/// A held run-directory lock; dropping it removes the lock file.
#[derive(Debug)]
pub struct RunLock {
    path: PathBuf,
    info: LockInfo,
}

/// Reads the lock at `path`; `None` when it does not exist.
pub fn read_lock(path: &Path) -> Result<Option<LockInfo>, TrainerError> {
    match fs::read_to_string(path) {
        Ok(text) => serde_json::from_str(&text)
            .map(Some)
            .map_err(|source| TrainerError::NotALock { path: path.to_path_buf(), source }),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(TrainerError::io(path, e)),
    }
}

/// The refusal when `holder` holds `path`.
fn held(path: &Path, holder: &LockInfo) -> TrainerError {
    TrainerError::Locked { path: path.to_path_buf(), pid: holder.pid, host: holder.host.clone() }
}

/// Refuses when a live trainer holds the lock of `run_dir` (without taking it).
pub fn check_free(run_dir: &Path) -> Result<(), TrainerError> {
    let path = run_dir.join(LOCK_FILE);
    match read_lock(&path)? {
        Some(holder) if holder.stale().is_none() => Err(held(&path, &holder)),
        _ => Ok(()),
    }
}

impl RunLock {
    /// Takes the lock of `run_dir` (which must exist); a stale lock is taken over, reported through `log`.
    pub fn acquire(run_dir: &Path, log: &dyn Fn(&str)) -> Result<Self, TrainerError> {
        let path = run_dir.join(LOCK_FILE);
        let info = LockInfo::current();
        let tmp = run_dir.join(format!(".{LOCK_FILE}.tmp-{}", info.pid));
        let json =
            serde_json::to_string_pretty(&info).map_err(|source| TrainerError::Json { path: path.clone(), source })?;
        fs::File::create(&tmp)
            .and_then(|mut f| f.write_all(json.as_bytes()).and_then(|()| f.sync_all()))
            .map_err(|e| TrainerError::io(&tmp, e))?;
        let result = (|| {
            for _ in 0..3 {
                match fs::hard_link(&tmp, &path) {
                    Ok(()) => return Ok(Self { path: path.clone(), info: info.clone() }),
                    Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
                    Err(e) => return Err(TrainerError::io(&path, e)),
                }
                let Some(holder) = read_lock(&path)? else { continue };
                let Some(why) = holder.stale() else { return Err(held(&path, &holder)) };
                log(&format!(
                    "taking over the stale lock {} of PID {} on {} ({why})",
                    path.display(),
                    holder.pid,
                    holder.host
                ));
                match fs::remove_file(&path) {
                    Ok(()) => {}
                    Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                    Err(e) => return Err(TrainerError::io(&path, e)),
                }
            }
            Err(TrainerError::LockContended { path: path.clone() })
        })();
        let _ = fs::remove_file(&tmp);
        result
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for RunLock {
    fn drop(&mut self) {
        // Only our own lock is removed (a lock taken over by someone else after ours was deemed stale stays).
        if read_lock(&self.path).ok().flatten().is_some_and(|l| l == self.info) {
            let _ = fs::remove_file(&self.path);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("m2depth-lock-{tag}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&d);
        fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_second_holder_is_refused_with_the_pid_and_the_lock_goes_with_the_first() {
        let d = dir("second");
        let first = RunLock::acquire(&d, &|_| {}).unwrap();
        let on_disk = read_lock(&d.join(LOCK_FILE)).unwrap().unwrap();
        assert_eq!((on_disk.pid, on_disk.host.clone()), (std::process::id(), host_name()));
        let err = RunLock::acquire(&d, &|_| {}).unwrap_err().to_string();
        assert!(err.contains(&format!("PID {}", std::process::id())), "{err}");
        assert!(check_free(&d).is_err());
        drop(first);
        assert!(!d.join(LOCK_FILE).exists());
        check_free(&d).unwrap();
        fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_dead_holders_lock_is_taken_over_and_a_foreign_hosts_is_not() {
        let d = dir("stale");
        // A process that has exited: its PID names no process (until reused, which the start time catches).
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let pid = child.id();
        child.wait().unwrap();
        let dead = LockInfo { pid, host: host_name(), start_ticks: Some(1), since_unix: 0 };
        fs::write(d.join(LOCK_FILE), serde_json::to_string(&dead).unwrap()).unwrap();
        let messages = std::cell::RefCell::new(Vec::new());
        let lock = RunLock::acquire(&d, &|m| messages.borrow_mut().push(m.to_string())).unwrap();
        let messages = messages.into_inner();
        assert_eq!(messages.len(), 1, "{messages:?}");
        assert!(messages[0].contains("stale") && messages[0].contains(&format!("PID {pid}")), "{messages:?}");
        assert_eq!(read_lock(lock.path()).unwrap().unwrap().pid, std::process::id());
        drop(lock);
        // Our own PID with another start time: a reused PID, stale. Another host: never taken over.
        let reused =
            LockInfo { pid: std::process::id(), host: host_name(), start_ticks: Some(u64::MAX), since_unix: 0 };
        assert!(reused.stale().is_some());
        let live = LockInfo::current();
        assert!(live.stale().is_none());
        let foreign = LockInfo { pid, host: format!("{}-elsewhere", host_name()), start_ticks: None, since_unix: 0 };
        fs::write(d.join(LOCK_FILE), serde_json::to_string(&foreign).unwrap()).unwrap();
        let err = RunLock::acquire(&d, &|_| {}).unwrap_err().to_string();
        assert!(err.contains(&format!("PID {pid}")) && err.contains("-elsewhere"), "{err}");
        // A file that is not a lock: refused naming it, never taken over.
        fs::write(d.join(LOCK_FILE), "not json").unwrap();
        let err = RunLock::acquire(&d, &|_| {}).unwrap_err();
        assert!(matches!(&err, TrainerError::NotALock { path, .. } if path == &d.join(LOCK_FILE)), "{err:?}");
        assert!(err.to_string().contains("not a trainer lock"), "{err}");
        fs::remove_dir_all(&d).unwrap();
    }
}
