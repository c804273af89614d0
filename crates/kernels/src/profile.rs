//! Opt-in timing of the forward pass by module, with the multiply–accumulates of its convolutions: where the time
//! goes and how far each module runs from the machine's GEMM rate (`examples/bench_modules.rs`, docs/BENCHMARKS.md).
//!
//! Off unless [`start`] was called on the thread; then each [`section`] records its wall time (the device synchronised at its
//! end, so GPU work is counted where it is issued) and the convolution MACs counted inside it by
//! [`crate::conv::Convolve`] (from the shapes: `N·C_out·P·C_in·taps`). Sections nest; a record's time and
//! MACs include those of its children. Off, a section costs one thread-local read.

use std::cell::RefCell;
use std::time::Instant;

use burn::tensor::Device;

// Per thread: the forward pass runs its modules on the calling thread (the backends' worker threads never enter a
// section), and concurrent forwards — parallel tests — do not mix their records.
thread_local! {
    static STATE: RefCell<Option<Profile>> = const { RefCell::new(None) };
}

#[derive(Default)]
struct Profile {
    open: Vec<&'static str>,
    records: Vec<Record>,
    conv_macs: u64,
}

/// One finished section.
#[derive(Clone, Debug, PartialEq)]
pub struct Record {
    /// The section's path, outermost first, joined by `/` (e.g. `stage4/mdr`).
    pub path: String,
    /// Nesting depth (0 = top level).
    pub depth: usize,
    /// Wall seconds, children included.
    pub seconds: f64,
    /// Convolution multiply–accumulates, children included.
    pub conv_macs: u64,
}

/// Starts recording on this thread (and forgets earlier records).
pub fn start() {
    STATE.with_borrow_mut(|s| *s = Some(Profile::default()));
}

/// Stops recording on this thread and returns the records in the order the sections finished.
pub fn finish() -> Vec<Record> {
    STATE.with_borrow_mut(|s| s.take().map(|p| p.records).unwrap_or_default())
}

/// Runs `f` as the section `name`; records it when profiling is on for this thread.
pub fn section<T>(name: &'static str, device: &Device, f: impl FnOnce() -> T) -> T {
    let Some(macs0) = STATE.with_borrow_mut(|s| {
        s.as_mut().map(|p| {
            p.open.push(name);
            p.conv_macs
        })
    }) else {
        return f();
    };
    let t0 = Instant::now();
    let out = f();
    // Best effort: a failed sync only makes this section's time include earlier queued work.
    let _ = device.sync();
    let seconds = t0.elapsed().as_secs_f64();
    STATE.with_borrow_mut(|s| {
        if let Some(p) = s.as_mut() {
            let record = Record {
                path: p.open.join("/"),
                depth: p.open.len().saturating_sub(1),
                seconds,
                conv_macs: p.conv_macs - macs0,
            };
            p.open.pop();
            p.records.push(record);
        }
    });
    out
}

/// Counts the MACs of one convolution (called by `Convolve`).
pub(crate) fn count_conv(macs: u64) {
    STATE.with_borrow_mut(|s| {
        if let Some(p) = s.as_mut() {
            p.conv_macs += macs;
        }
    });
}

#[cfg(test)]
mod tests {
    use burn::nn::PaddingConfig2d;
    use burn::nn::conv::Conv2dConfig;
    use burn::tensor::Tensor;

    use super::*;
    use crate::conv::Convolve;

    #[test]
    fn sections_nest_and_count_the_macs_of_their_convolutions() {
        let device = Device::flex();
        let conv = Conv2dConfig::new([3, 4], [3, 3]).with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1)).init(&device);
        let x = Tensor::<4>::zeros([2, 3, 5, 6], &device);
        // Nothing is recorded while off.
        section("ignored", &device, || conv.convolve(x.clone()));
        start();
        section("outer", &device, || {
            section("inner", &device, || conv.convolve(x.clone()));
            conv.convolve(x.clone())
        });
        let records = finish();
        // One convolution = N·C_out·H·W·C_in·9 = 2·4·30·3·9 MACs.
        let one = 2 * 4 * 30 * 3 * 9;
        assert_eq!(records.len(), 2, "{records:?}");
        assert_eq!((records[0].path.as_str(), records[0].depth, records[0].conv_macs), ("outer/inner", 1, one));
        assert_eq!((records[1].path.as_str(), records[1].depth, records[1].conv_macs), ("outer", 0, 2 * one));
        assert!(records[1].seconds >= records[0].seconds);
    }
}
