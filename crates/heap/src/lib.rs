//! The allocator of pih's training processes (the `train` binary, its bench, the step probe):
//! [mimalloc](https://github.com/microsoft/mimalloc), told by [`keep_freed_memory`] to keep
//! the memory it frees instead of returning it to the operating system.
//!
//! A training step on the flex backend allocates and frees the same large tensor buffers every
//! step (the paper shape's activations and patch matrices are tens to hundreds of MiB each).
//! By default mimalloc hands freed memory back to the kernel at its first collection after it
//! has lain free for `purge_delay` (1000 ms in mimalloc 3; `tests/purge.rs` shows both this and
//! the kept memory); a step of the paper shape takes longer than that,
//! so each step faults its buffers in again, a page at a time, and the kernel zeroes every page.
//! How much that costs depends on the machine (on a virtual machine a fault can also be the
//! host's): `docs/results/training-speed.md` has the measured figures.
//!
//! A binary declares the allocator and calls [`keep_freed_memory`] first thing in `main`:
//!
//! ```no_run
//! #[global_allocator]
//! static ALLOCATOR: heap::MiMalloc = heap::MiMalloc;
//!
//! fn main() {
//!     heap::keep_freed_memory();
//!     // ...
//! }
//! ```
//!
//! The memory a process keeps is its peak, which a training run reaches in its first step and
//! holds to its end anyway. `MIMALLOC_PURGE_DELAY` in the environment still wins (mimalloc
//! reads it at start-up): `MIMALLOC_PURGE_DELAY=1000` gives mimalloc's default back.

use std::ffi::c_long;

pub use mimalloc::MiMalloc;

/// mimalloc 3's `mi_option_purge_delay` (`include/mimalloc.h` of libmimalloc-sys 0.1.49's
/// `c_src/mimalloc/v3`: the sixteenth option of `mi_option_e`). libmimalloc-sys names no
/// constant for it; `tests/purge.rs` checks by its effect that this index is the purge delay.
pub const PURGE_DELAY_OPTION: libmimalloc_sys::mi_option_t = 15;

/// Tells mimalloc never to return freed memory to the operating system, unless
/// `MIMALLOC_PURGE_DELAY` in the environment says otherwise. Call it at the start of `main`,
/// in a binary whose global allocator is [`MiMalloc`]; elsewhere it changes nothing pih uses.
pub fn keep_freed_memory() {
    set_purge_delay_default(-1);
}

/// The purge delay in milliseconds mimalloc uses now (−1: never).
pub fn purge_delay() -> c_long {
    // SAFETY: `mi_option_get` reads one entry of mimalloc's option table, bounds-checked by
    // mimalloc itself; no pointer crosses the call.
    #[allow(unsafe_code)]
    unsafe {
        libmimalloc_sys::mi_option_get(PURGE_DELAY_OPTION)
    }
}

/// Sets the purge delay (milliseconds, −1: never) where the environment did not.
pub fn set_purge_delay_default(milliseconds: c_long) {
    // SAFETY: `mi_option_set_default` writes one integer entry of mimalloc's option table
    // (bounds-checked by mimalloc) when the environment has not set it; no pointer crosses the
    // call, and mimalloc reads the entry anew at each purge.
    #[allow(unsafe_code)]
    unsafe {
        libmimalloc_sys::mi_option_set_default(PURGE_DELAY_OPTION, milliseconds)
    };
}
