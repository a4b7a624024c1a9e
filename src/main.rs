//! The `lumifit` command: everything is in [`lumifit::cli`].

fn main() {
    keep_freed_memory_for_reuse();
    lumifit::cli::main();
}

/// glibc serves each allocation over its mmap threshold (128 KiB at first, at most
/// 32 MiB) with fresh pages and returns them on free, so a fit's per-call buffers (LM sums
/// of thousands of clusters, lavapipe's device memory) fault in every page again on every
/// call: 1.5 µs a page on this kind of virtual machine, about a tenth of a fit on lavapipe
/// (docs/measurements.md, 2026-12-25 b). Above 64 MiB (the big scans' sample arrays) pages
/// still come and go with their allocation, and at most 128 MiB free at the heap's top is
/// kept.
fn keep_freed_memory_for_reuse() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets allocator parameters; it is called before any thread.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 64 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 128 << 20);
    }
}
