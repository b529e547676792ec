//! The C allocator's settings for training on the CPU (the processes that run these kernels:
//! `train`, `eval`, the benchmarks). Every training step allocates and frees
//! activation and gradient buffers of megabytes. By default glibc's `malloc` gives such blocks back
//! to the kernel when they are freed (`munmap`, or trimming the heap), so the next step's buffers
//! are fresh pages: a page fault and the kernel zeroing each 4 KiB. In the default VQ-VAE's
//! training step that was about 5 % of the CPU time, spent in the kernel (`cargo bench --bench
//! vqvae_step` under `/usr/bin/time`: 1.3 s of system time in 14 s, 0.4 s with these settings).

/// Keeps freed memory in the process for reuse: blocks below 32 MiB (glibc's largest mmap
/// threshold) come from the heap, and the heap is trimmed only when more than 1 GiB at its top
/// is free. The resident size stays at its peak instead of shrinking between steps. Call it first
/// thing in `main`; elsewhere than glibc on Linux it does nothing.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: `mallopt` takes the allocator's lock; these are documented parameters and values.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
    }
}
