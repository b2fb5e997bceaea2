//! How many threads the continuum's plans and loops may use.
//!
//! Plans size their scratch and their splits for the rayon pool they are built in, and the
//! per-agent loops split only when that pool has more than one thread. [`serial`] runs a
//! closure as if on a one-thread pool without handing it to one: plans built inside it are
//! single-threaded, and the loops it runs stay on the calling thread. A caller that evaluates
//! a controller once per call on one thread (the Python binding) then pays no hand-off to a
//! pool thread per call.

use std::cell::Cell;

thread_local! {
    static SERIAL: Cell<bool> = const { Cell::new(false) };
}

/// The threads available to the calling code: 1 inside [`serial`], else the size of the
/// current rayon pool.
#[inline]
pub fn available() -> usize {
    if SERIAL.with(Cell::get) {
        1
    } else {
        rayon::current_num_threads()
    }
}

/// Runs `f` on the calling thread with [`available`] = 1 (also when `f` panics, the previous
/// setting is restored on the way out).
pub fn serial<R>(f: impl FnOnce() -> R) -> R {
    struct Restore(bool);
    impl Drop for Restore {
        fn drop(&mut self) {
            SERIAL.with(|s| s.set(self.0));
        }
    }
    let _restore = Restore(SERIAL.with(|s| s.replace(true)));
    f()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn serial_reports_one_thread_and_restores() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        pool.install(|| {
            assert_eq!(available(), 2);
            assert_eq!(serial(|| serial(available)), 1);
            assert_eq!(available(), 2);
            let r = std::panic::catch_unwind(|| serial(|| panic!("inside")));
            assert!(r.is_err());
            assert_eq!(available(), 2);
        });
    }
}
