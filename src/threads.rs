//! Scoped helper threads that start on another core at once.
//!
//! The parse and the stage-2 selection split their work over a thread or two that live a few
//! milliseconds. Linux places a new thread on its creator's core when the other cores have been
//! idle (on this 2-core VM every time the machine was quiet), and the idle core takes it over
//! only at a later scheduler tick: `perf sched timehist` of `gyrocal fit` showed the first parse
//! thread waiting 3.6 ms to run while the other core idled, and the creator then waiting 4 ms
//! for that core, so the "parallel" parse of the standard session ran on one core
//! (0.98 CPUs utilised; BENCHMARKS.md, "Helper threads placed on the idle core").
//!
//! So the creator yields once, which lets the new thread run at once if it was queued behind
//! it, and the new thread, finding itself on its creator's core, moves to the other cores it may
//! use (`sched_setaffinity` without the creator's core, which migrates it at once) and then
//! gives itself its whole mask back, staying where it landed. Where the thread already starts
//! elsewhere, or only one core is allowed, nothing is changed.

use std::thread::{Scope, ScopedJoinHandle};

/// Spawns `f` on `scope`, started on a core other than this thread's where one is allowed.
pub fn spawn_elsewhere<'scope, T, F>(
    scope: &'scope Scope<'scope, '_>,
    f: F,
) -> ScopedJoinHandle<'scope, T>
where
    F: FnOnce() -> T + Send + 'scope,
    T: Send + 'scope,
{
    let creator = current_cpu();
    let handle = scope.spawn(move || {
        if let Some(cpu) = creator {
            let _ = leave_cpu(cpu);
        }
        f()
    });
    std::thread::yield_now();
    handle
}

#[cfg(target_os = "linux")]
fn current_cpu() -> Option<usize> {
    // SAFETY: sched_getcpu has no arguments and no preconditions.
    let cpu = unsafe { libc::sched_getcpu() };
    usize::try_from(cpu).ok()
}

#[cfg(not(target_os = "linux"))]
fn current_cpu() -> Option<usize> {
    None
}

/// Moves the calling thread off `cpu` if it runs there and may run elsewhere, then restores its
/// mask; returns the core it moved to. Any failure leaves the thread where the scheduler put it:
/// this is only placement.
#[cfg(target_os = "linux")]
fn leave_cpu(cpu: usize) -> Option<usize> {
    if current_cpu() != Some(cpu) || cpu >= libc::CPU_SETSIZE as usize {
        return None;
    }
    // SAFETY: a zeroed cpu_set_t is the empty set; the calls get its exact size and a pointer
    // to it, which lives across them.
    unsafe {
        let mut allowed: libc::cpu_set_t = std::mem::zeroed();
        let size = std::mem::size_of::<libc::cpu_set_t>();
        if libc::sched_getaffinity(0, size, &mut allowed) != 0 || libc::CPU_COUNT(&allowed) < 2 {
            return None;
        }
        let mut elsewhere = allowed;
        libc::CPU_CLR(cpu, &mut elsewhere);
        // For the calling thread the kernel has migrated it by the time this returns.
        if libc::sched_setaffinity(0, size, &elsewhere) != 0 {
            return None;
        }
        let moved_to = current_cpu();
        libc::sched_setaffinity(0, size, &allowed);
        moved_to
    }
}

#[cfg(not(target_os = "linux"))]
fn leave_cpu(_cpu: usize) -> Option<usize> {
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_thread_spawned_elsewhere_returns_its_result() {
        let data = [1u64, 2, 3];
        let sum = std::thread::scope(|scope| {
            spawn_elsewhere(scope, || data.iter().sum::<u64>())
                .join()
                .unwrap()
        });
        assert_eq!(sum, 6);
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn leaving_a_core_moves_the_thread_off_it_and_gives_its_mask_back() {
        // SAFETY: as in `leave_cpu`.
        let allowed = || unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set);
            libc::CPU_COUNT(&set)
        };
        std::thread::scope(|scope| {
            scope.spawn(|| {
                let before = allowed();
                // The scheduler may move the thread between reading its core and leaving it;
                // then there is nothing to leave, and it tries again.
                let moved = (0..1000).find_map(|_| {
                    let here = current_cpu().expect("sched_getcpu");
                    leave_cpu(here).map(|to| (here, to))
                });
                assert_eq!(allowed(), before, "the whole mask is given back");
                match moved {
                    Some((here, to)) => assert_ne!(to, here, "off the core it left"),
                    None => assert_eq!(before, 1, "with two cores or more it moves"),
                }
                // Not on that core (any more): nothing to do.
                assert_eq!(leave_cpu(usize::MAX >> 1), None);
            });
        });
    }
}
