//! Progress bars for the per-view loops of the commands. indicatif draws on a terminal only, so logs stay clean.

use indicatif::{ProgressBar, ProgressStyle};

/// A bar over `len` views, labelled with what is being done to them.
pub fn views_bar(len: usize, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len as u64);
    // A fixed template: it always parses (`expect` is on our own constant, not on user data).
    let style = ProgressStyle::with_template("{msg:>10} {bar:30} {pos}/{len} views  {elapsed_precise} (eta {eta})")
        .expect("valid progress template");
    bar.set_style(style);
    bar.set_message(what.to_string());
    bar
}

/// Starts the bar over again for the next phase of the same views.
pub fn next_phase(bar: &ProgressBar, len: usize, what: &str) {
    bar.set_length(len as u64);
    bar.reset();
    bar.set_message(what.to_string());
}
