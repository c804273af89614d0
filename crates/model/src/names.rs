//! Lists of tensor names in error messages: the count and the first few, not hundreds of names on one line.
//!
//! A weight file for another network misses every tensor of this one (238 for the DFM); the message gives the count,
//! the first [`SHOWN`] names and what the file holds instead. `--verbose` (of `m2depth` and `trainer`, through
//! [`set_verbose`]) lists them all.

use std::fmt;
use std::sync::atomic::{AtomicBool, Ordering};

/// How many names a message shows unless verbose.
pub const SHOWN: usize = 5;

static VERBOSE: AtomicBool = AtomicBool::new(false);

/// Whether messages list every name (the binaries' `--verbose`).
pub fn set_verbose(verbose: bool) {
    VERBOSE.store(verbose, Ordering::Relaxed);
}

/// `names` as `` `a`, `b`, `c`, `d`, `e` and 233 more (--verbose lists all) ``; all of them when verbose.
pub struct NameList<'a>(pub &'a [String]);

impl fmt::Display for NameList<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let all = VERBOSE.load(Ordering::Relaxed);
        let shown = if all { self.0.len() } else { self.0.len().min(SHOWN) };
        for (i, name) in self.0[..shown].iter().enumerate() {
            write!(f, "{}`{name}`", if i == 0 { "" } else { ", " })?;
        }
        if shown < self.0.len() {
            write!(f, " and {} more (--verbose lists all)", self.0.len() - shown)?;
        }
        Ok(())
    }
}

/// "lacks N tensors of the network: … ; the file holds M it has no place for: …" for a load that found `missing`
/// model tensors and `unexpected` file tensors (either may be empty).
pub fn mismatch_message(missing: &[String], unexpected: &[String]) -> String {
    let mut message = format!("lacks {} tensor(s) of the network: {}", missing.len(), NameList(missing));
    if unexpected.is_empty() {
        message.push_str("; the file has no other tensors");
    } else {
        message.push_str(&format!(
            "; instead it holds {} tensor(s) the network has no place for: {}",
            unexpected.len(),
            NameList(unexpected)
        ));
    }
    message
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_long_list_shows_its_count_and_first_names_and_all_when_verbose() {
        let missing: Vec<String> = (0..238).map(|i| format!("blocks.{i}.weight")).collect();
        let unexpected = vec!["model.head.weight".to_string()];
        let message = mismatch_message(&missing, &unexpected);
        assert_eq!(
            message,
            "lacks 238 tensor(s) of the network: `blocks.0.weight`, `blocks.1.weight`, `blocks.2.weight`, \
             `blocks.3.weight`, `blocks.4.weight` and 233 more (--verbose lists all); instead it holds 1 tensor(s) \
             the network has no place for: `model.head.weight`"
        );
        set_verbose(true);
        let all = NameList(&missing).to_string();
        set_verbose(false);
        assert_eq!(all.matches('`').count(), 2 * 238, "every name, quoted");
        assert!(!all.contains("more"));
    }
}
