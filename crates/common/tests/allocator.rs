//! `keep_freed_memory` against glibc's own account of its memory (`mallinfo2`): blocks below the raised mmap
//! threshold come from the heap, and freeing them hands nothing back to the kernel. Without the test harness, so
//! that it runs on the main thread and its blocks come from glibc's main heap (a spawned thread's arena gives back
//! whole empty heaps whatever the trim threshold).

#[cfg(all(target_os = "linux", target_env = "gnu"))]
#[allow(unsafe_code)] // glibc's statistics
fn main() {
    use std::hint::black_box;
    // SAFETY: mallinfo2 only reads malloc's statistics.
    let info = || unsafe { libc::mallinfo2() };
    // 20 blocks of 30 MiB: each above glibc's default mmap threshold (128 KiB, raised to at most 32 MiB as it
    // goes) and below ours; 600 MiB in all, more than the heap keeps at its top with ours (256 MiB).
    let (block, count) = (30 << 20, 20);

    // glibc's defaults: a block is mapped on its own. Kept until the end: freeing it would raise glibc's own
    // threshold to its size.
    let before = info().hblkhd;
    let first = black_box(vec![1u8; block]);
    assert!(info().hblkhd >= before + block, "with glibc's defaults a 30 MiB block is mmapped");

    assert!(common::allocator::keep_freed_memory());
    let mapped = info().hblkhd;
    let blocks: Vec<Vec<u8>> = (0..count).map(|i| black_box(vec![i as u8; block])).collect();
    let during = info();
    assert!(
        during.hblkhd < mapped + block,
        "the blocks came from mmaps of their own: {mapped} → {} bytes",
        during.hblkhd
    );
    assert!(during.arena >= count * block, "the heap holds the blocks: {} bytes", during.arena);
    drop(blocks);
    let after = info();
    assert!(after.arena >= count * block, "freeing them gave the heap back: {} → {} bytes", during.arena, after.arena);
    assert!(after.fordblks >= count * block, "the freed blocks are kept as free heap memory: {} bytes", after.fordblks);
    drop(first);
    println!("test freed_blocks_stay_in_the_heap_after_keep_freed_memory ... ok");
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn main() {
    println!("keep_freed_memory sets glibc's malloc only: nothing to check on this target");
}
