//! `keep_freed_memory` against glibc's own account of its memory (`mallinfo2`): blocks above glibc's largest mmap
//! threshold come from the heap, and freeing more than its largest settable trim threshold (2 GiB) hands nothing
//! back to the kernel. Without the test harness, so that it runs on the main thread and its blocks come from
//! glibc's main heap (a spawned thread's arena gives back whole empty heaps whatever the trim threshold).

#[cfg(all(target_os = "linux", target_env = "gnu"))]
#[allow(unsafe_code)] // glibc's statistics
fn main() {
    use std::alloc::{Layout, alloc, dealloc};
    // SAFETY: mallinfo2 only reads malloc's statistics.
    let info = || unsafe { libc::mallinfo2() };
    // 24 blocks of 100 MiB: each above glibc's largest mmap threshold (32 MiB); 2.4 GiB in all, more than a
    // positive trim threshold can keep (an int). Allocated and never written, so the test's resident memory stays
    // small; aligned as malloc aligns, so Rust calls malloc itself (not memalign).
    let (block, count) = (100 << 20, 24);
    let layout = Layout::from_size_align(block, 8).unwrap();
    // SAFETY: the layout's size is non-zero; a null pointer (out of memory) is refused. black_box: an allocation
    // nothing reads may be optimised away.
    let allocate = || {
        let p = std::hint::black_box(unsafe { alloc(layout) });
        assert!(!p.is_null(), "out of memory");
        p
    };
    // SAFETY: every pointer freed came from `allocate` with this layout and is freed once.
    let free = |p: *mut u8| unsafe { dealloc(p, layout) };

    // glibc's defaults: a block is mapped on its own. Kept until the end: freeing it would raise glibc's own
    // threshold to its size.
    let before = info().hblkhd;
    let first = allocate();
    assert!(info().hblkhd >= before + block, "with glibc's defaults a 100 MiB block is mmapped");

    assert!(common::allocator::keep_freed_memory());
    let mapped = info().hblkhd;
    let blocks: Vec<*mut u8> = (0..count).map(|_| allocate()).collect();
    let during = info();
    assert!(
        during.hblkhd < mapped + block,
        "the blocks came from mmaps of their own: {mapped} → {} bytes",
        during.hblkhd
    );
    assert!(during.arena >= count * block, "the heap holds the blocks: {} bytes", during.arena);
    blocks.into_iter().for_each(free);
    let after = info();
    assert!(after.arena >= count * block, "freeing them gave the heap back: {} → {} bytes", during.arena, after.arena);
    assert!(after.fordblks >= count * block, "the freed blocks are kept as free heap memory: {} bytes", after.fordblks);
    free(first);
    println!("test freed_blocks_stay_in_the_heap_after_keep_freed_memory ... ok");
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn main() {
    println!("keep_freed_memory sets glibc's malloc only: nothing to check on this target");
}
