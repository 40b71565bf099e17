#![allow(clippy::unwrap_used, clippy::expect_used)]
//! `heap::PURGE_DELAY_OPTION` is mimalloc's purge delay, checked by what it does to the
//! process's resident memory: with the delay at 0 a freed 64 MiB buffer goes back to the
//! kernel at once, with mimalloc's default of 1 s at its first collection after that second;
//! after `keep_freed_memory` it stays resident through the same pause and collection.
//! (Resident memory, not page faults: where the kernel backs the buffer with 2 MiB pages,
//! 64 MiB fault in 32 times.)

#[global_allocator]
static ALLOCATOR: heap::MiMalloc = heap::MiMalloc;

const LEN: usize = 64 << 20;
const PAGE: usize = 4096;

/// This process's resident memory in bytes (`/proc/self/statm`, second field, in pages).
fn resident() -> usize {
    let statm = std::fs::read_to_string("/proc/self/statm").unwrap();
    let pages: usize = statm.split_whitespace().nth(1).unwrap().parse().unwrap();
    pages * PAGE
}

/// How much of a freed buffer of `LEN` bytes is still resident `pause` after it was freed and
/// a collection then (which runs the purges that are due).
fn resident_after_free(pause: std::time::Duration) -> usize {
    let mut buffer = Vec::<u8>::with_capacity(LEN);
    buffer.resize(LEN, 1);
    let buffer = std::hint::black_box(buffer);
    let touched = resident();
    drop(buffer);
    std::thread::sleep(pause);
    // SAFETY: `mi_collect` takes no pointer; it runs mimalloc's due purges on this thread.
    #[allow(unsafe_code)]
    unsafe {
        libmimalloc_sys::mi_collect(false)
    };
    LEN.saturating_sub(touched.saturating_sub(resident()))
}

#[test]
fn freed_memory_stays_resident_after_keep_freed_memory_and_not_with_mimallocs_delays() {
    assert!(
        std::env::var_os("MIMALLOC_PURGE_DELAY").is_none(),
        "the environment sets MIMALLOC_PURGE_DELAY: this test checks the defaults"
    );
    heap::set_purge_delay_default(0);
    assert_eq!(heap::purge_delay(), 0);
    let purged = resident_after_free(std::time::Duration::from_millis(50));

    heap::set_purge_delay_default(1000);
    let delayed = resident_after_free(std::time::Duration::from_millis(1500));

    heap::keep_freed_memory();
    assert_eq!(heap::purge_delay(), -1);
    let kept = resident_after_free(std::time::Duration::from_millis(1500));

    println!(
        "still resident after free: delay 0: {purged} B, 1 s: {delayed} B, kept: {kept} B of {LEN}"
    );
    assert!(
        purged <= LEN / 4,
        "with the purge delay at 0, {purged} of {LEN} freed bytes stayed resident"
    );
    assert!(
        delayed <= LEN / 4,
        "1.5 s after the free, past mimalloc's default delay of 1 s, {delayed} of {LEN} bytes stayed"
    );
    assert!(
        kept >= LEN - LEN / 8,
        "with freed memory kept, only {kept} of {LEN} freed bytes stayed resident"
    );
}
