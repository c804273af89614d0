//! The host allocator set for tensor work: keep freed memory for the next pass instead of handing it back.
//!
//! A training step on a CPU backend allocates and frees gigabytes of activation buffers. glibc's defaults serve
//! every block above a threshold (128 KiB at first, 32 MiB at most) with its own `mmap` and give freed memory at
//! the top of the heap back to the kernel, so each pass faults and zeroes the same pages again: a tenth of a
//! 512×640 training step's time with blocks up to 32 MiB kept, a quarter of a step that keeps MDR's whole graph
//! when the larger ones (full-resolution gate maps, convolution columns) are mapped on their own (docs/BENCHMARKS.md
//! "The host allocator"). [`keep_freed_memory`] serves every block from the heap and never trims it, which is what
//! PyTorch's caching allocators do on their devices: a process keeps its peak.

/// Blocks glibc may map on their own: none, so every block comes from the heap, whose freed memory is reused.
pub const MMAP_MAX: i32 = 0;
/// Free memory at the top of the heap is handed back above this: never (`-1`, mallopt(3)).
pub const TRIM_THRESHOLD: i32 = -1;
/// What the heap grows by beyond each request, so that a pass's growing buffers take fewer `brk` calls.
pub const TOP_PAD: i32 = 256 << 20;

/// Sets glibc's malloc to keep freed memory ([`MMAP_MAX`], [`TRIM_THRESHOLD`], [`TOP_PAD`]); call once at the
/// start of `main`. Does nothing, and returns `false`, where the C library is not glibc or where the user set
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
    let settings = [(libc::M_MMAP_MAX, MMAP_MAX), (libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD), (libc::M_TOP_PAD, TOP_PAD)];
    // SAFETY: mallopt only sets malloc's parameters (under its own lock).
    settings.iter().all(|&(param, value)| unsafe { libc::mallopt(param, value) } == 1)
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn set_glibc_malloc() -> bool {
    false
}
