//! The host allocator set for tensor work: keep freed memory for the next pass instead of handing it back.
//!
//! A training step on a CPU backend allocates and frees gigabytes of activation buffers. glibc's defaults serve
//! every block above a threshold that starts at 128 KiB with its own `mmap` and give freed memory at the top of
//! the heap back to the kernel, so the next pass faults and zeroes the same pages again (a tenth of a 512×640
//! training step's time here, docs/BENCHMARKS.md "The host allocator"). [`keep_freed_memory`] raises both
//! thresholds, which is what PyTorch's caching allocators do on their devices.

/// Blocks up to this size come from the heap, whose freed memory is reused (glibc's largest mmap threshold
/// on 64-bit targets).
pub const MMAP_THRESHOLD: usize = 32 << 20;
/// Free memory at the top of the heap is handed back only above this (the most `mallopt` takes: an `int`).
pub const TRIM_THRESHOLD: usize = i32::MAX as usize;
/// What the heap grows by beyond each request, so that a pass's growing buffers take fewer `brk` calls.
pub const TOP_PAD: usize = 256 << 20;

/// Sets glibc's malloc to keep freed memory ([`MMAP_THRESHOLD`], [`TRIM_THRESHOLD`], [`TOP_PAD`]); call once at
/// the start of `main`. Does nothing, and returns `false`, where the C library is not glibc or where the user set
/// malloc's tunables already (`GLIBC_TUNABLES` naming a `glibc.malloc.` one: theirs stand).
pub fn keep_freed_memory() -> bool {
    if std::env::var("GLIBC_TUNABLES").is_ok_and(|t| t.contains("glibc.malloc.")) {
        return false;
    }
    set_glibc_malloc()
}

#[cfg(all(target_os = "linux", target_env = "gnu"))]
#[allow(unsafe_code)] // the C library's own calls
fn set_glibc_malloc() -> bool {
    let settings = [
        (libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD),
        (libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD),
        (libc::M_TOP_PAD, TOP_PAD),
    ];
    // SAFETY: mallopt only sets malloc's parameters (under its own lock); every value fits a C int.
    settings.iter().all(|&(param, value)| unsafe { libc::mallopt(param, value as libc::c_int) } == 1)
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn set_glibc_malloc() -> bool {
    false
}
