//! Proof that a realtime path does not allocate: a counting global allocator for tests.
//!
//! A test installs it (`#[global_allocator] static A: CountingAllocator = CountingAllocator;`)
//! and runs the code under test inside [`count_allocations`]: every allocation made on the
//! calling thread meanwhile is counted by size, so a test can pin down exactly what a
//! library it cannot change allocates and fail on anything else.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

/// Distinct allocation sizes recorded; more distinct sizes count in `other_sizes`.
const SIZES: usize = 16;

static SIZE: [AtomicU64; SIZES] = [const { AtomicU64::new(0) }; SIZES];
static COUNT: [AtomicU64; SIZES] = [const { AtomicU64::new(0) }; SIZES];
static OTHER_SIZES: AtomicU64 = AtomicU64::new(0);
static REALLOCS: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

/// The system allocator, counting what the thread inside [`count_allocations`] allocates.
pub struct CountingAllocator;

fn record(size: usize) {
    let size = size as u64 + 1; // 0 marks a free slot
    for (s, c) in SIZE.iter().zip(&COUNT) {
        match s.compare_exchange(0, size, Ordering::Relaxed, Ordering::Relaxed) {
            Ok(_) => {
                c.fetch_add(1, Ordering::Relaxed);
                return;
            }
            Err(v) if v == size => {
                c.fetch_add(1, Ordering::Relaxed);
                return;
            }
            Err(_) => {}
        }
    }
    OTHER_SIZES.fetch_add(1, Ordering::Relaxed);
}

// SAFETY: every call is forwarded to the system allocator unchanged; counting only reads
// a thread-local flag and updates atomics (no allocation inside the allocator).
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.with(Cell::get) {
            record(layout.size());
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.with(Cell::get) {
            REALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// What the counted code allocated.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Allocations {
    /// (size in bytes, allocations of that size), in order of first appearance.
    pub by_size: Vec<(usize, u64)>,
    /// Allocations of sizes beyond the first 16 distinct ones.
    pub other_sizes: u64,
    pub reallocations: u64,
}

impl Allocations {
    pub fn total(&self) -> u64 {
        self.by_size.iter().map(|(_, n)| n).sum::<u64>() + self.other_sizes + self.reallocations
    }

    /// Allocations of any size but `size`.
    pub fn except(&self, size: usize) -> u64 {
        self.total() - self.of(size)
    }

    pub fn of(&self, size: usize) -> u64 {
        self.by_size
            .iter()
            .find(|(s, _)| *s == size)
            .map_or(0, |(_, n)| *n)
    }
}

/// Counts allocations across several calls on this thread: [`Counter::run`] counts,
/// [`Counter::finish`] reports. Only one counter may be live in a process at a time.
pub struct Counter(());

impl Counter {
    /// Starts from zero.
    pub fn start() -> Counter {
        for (s, c) in SIZE.iter().zip(&COUNT) {
            s.store(0, Ordering::Relaxed);
            c.store(0, Ordering::Relaxed);
        }
        OTHER_SIZES.store(0, Ordering::Relaxed);
        REALLOCS.store(0, Ordering::Relaxed);
        Counter(())
    }

    /// Runs `f`, counting what this thread allocates meanwhile.
    pub fn run<R>(&self, f: impl FnOnce() -> R) -> R {
        COUNTING.with(|c| c.set(true));
        let r = f();
        COUNTING.with(|c| c.set(false));
        r
    }

    pub fn finish(self) -> Allocations {
        let by_size = SIZE
            .iter()
            .zip(&COUNT)
            .filter_map(|(s, c)| {
                let s = s.load(Ordering::Relaxed);
                (s != 0).then(|| (s as usize - 1, c.load(Ordering::Relaxed)))
            })
            .collect();
        Allocations {
            by_size,
            other_sizes: OTHER_SIZES.load(Ordering::Relaxed),
            reallocations: REALLOCS.load(Ordering::Relaxed),
        }
    }
}

/// Runs `f` once and reports what this thread allocated in it.
pub fn count_allocations<R>(f: impl FnOnce() -> R) -> (R, Allocations) {
    let c = Counter::start();
    let r = c.run(f);
    (r, c.finish())
}
