//! The fuzz targets' global allocator: the system allocator, aborting the process (a
//! crash that libFuzzer reports and saves) when one allocation request exceeds
//! 64 MiB + 64 x the length of the input being run, the bound `tests/mutation.rs` uses.
//!
//! Without a sanitizer (`-s none`) libFuzzer's own `-malloc_limit_mb` sees no allocation,
//! and an untouched `Vec::with_capacity(count)` would not raise the RSS either, so a
//! parser that trusted a count field would otherwise go unnoticed.

use std::alloc::{GlobalAlloc, Layout, System};
use std::io::Write;
use std::sync::atomic::{AtomicUsize, Ordering};

/// The current bound in bytes (none until the first input).
static LIMIT: AtomicUsize = AtomicUsize::new(usize::MAX);

/// Sets the bound for an input of `len` bytes; call first thing in the target.
pub fn set_input_len(len: usize) {
    LIMIT.store((64 << 20) + 64 * len, Ordering::Relaxed);
}

fn check(size: usize) {
    if size > LIMIT.load(Ordering::Relaxed) {
        // No formatting: nothing here may allocate.
        let _ = std::io::stderr()
            .write_all(b"alloc_guard: one allocation above 64 MiB + 64 x input length\n");
        std::process::abort();
    }
}

/// See the module documentation.
pub struct Guard;

unsafe impl GlobalAlloc for Guard {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        check(layout.size());
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        check(layout.size());
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        check(new_size);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}
