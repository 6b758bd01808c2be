//! Deterministic seeding and the thread pool that runs simulations.
//!
//! Owns seed derivation (splitmix64 over the run seed and labelled parts) and an indexed parallel
//! map over `std::thread::scope`; it knows nothing of what a simulation does. Results are stored
//! by index and every task's randomness comes from its own derived seed, so the output does not
//! depend on the number of threads or the scheduling order.

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use super::SimError;

fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A stable 64-bit hash of a label (FNV-1a), for naming seed streams.
pub fn label_hash(label: &str) -> u64 {
    label.bytes().fold(0xCBF2_9CE4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01B3)
    })
}

/// The seed of a sub-stream: mixes the parent seed with each part in order.
pub fn derive_seed(seed: u64, parts: &[u64]) -> u64 {
    parts
        .iter()
        .fold(splitmix64(seed), |h, &p| splitmix64(h ^ splitmix64(p)))
}

/// The seed of a labelled sub-stream (`derive_seed(seed, [hash(label), parts..])`).
pub fn labelled_seed(seed: u64, label: &str, parts: &[u64]) -> u64 {
    let mut all = Vec::with_capacity(parts.len() + 1);
    all.push(label_hash(label));
    all.extend_from_slice(parts);
    derive_seed(seed, &all)
}

/// A progress bar on stderr (not drawn when stderr is not a terminal).
pub fn progress_bar(len: u64, message: &str) -> ProgressBar {
    let bar = ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::stderr());
    if let Ok(style) =
        ProgressStyle::with_template("{msg} [{elapsed_precise}] {wide_bar} {pos}/{len} (eta {eta})")
    {
        bar.set_style(style);
    }
    bar.set_message(message.to_string());
    bar
}

/// Runs `task(i)` for i in 0..count on `threads` worker threads, ticking `progress` once per
/// task; returns the results in index order, or the error of the lowest failing index.
pub fn run_indexed<T, F>(
    count: usize,
    threads: usize,
    progress: &ProgressBar,
    task: F,
) -> Result<Vec<T>, SimError>
where
    T: Send,
    F: Fn(usize) -> Result<T, SimError> + Sync,
{
    let next = AtomicUsize::new(0);
    let failed = AtomicBool::new(false);
    let slots: Mutex<Vec<Option<Result<T, SimError>>>> =
        Mutex::new((0..count).map(|_| None).collect());
    let workers = threads.clamp(1, count.max(1));
    std::thread::scope(|scope| {
        for _ in 0..workers {
            scope.spawn(|| {
                loop {
                    if failed.load(Ordering::Relaxed) {
                        break;
                    }
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    if i >= count {
                        break;
                    }
                    let result = task(i);
                    if result.is_err() {
                        failed.store(true, Ordering::Relaxed);
                    }
                    progress.inc(1);
                    if let Ok(mut s) = slots.lock() {
                        s[i] = Some(result);
                    }
                }
            });
        }
    });
    let slots = slots
        .into_inner()
        .map_err(|_| SimError::Invalid("a simulation thread panicked".into()))?;
    let mut out = Vec::with_capacity(count);
    for (i, slot) in slots.into_iter().enumerate() {
        match slot {
            Some(Ok(v)) => out.push(v),
            Some(Err(e)) => return Err(e),
            None => {
                return Err(SimError::Invalid(format!(
                    "simulation {i} did not run (an earlier one failed)"
                )));
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_are_stable_and_distinct() {
        assert_eq!(derive_seed(1, &[2, 3]), derive_seed(1, &[2, 3]));
        assert_ne!(derive_seed(1, &[2, 3]), derive_seed(1, &[3, 2]));
        assert_ne!(derive_seed(1, &[0]), derive_seed(2, &[0]));
        assert_ne!(labelled_seed(0, "a", &[]), labelled_seed(0, "b", &[]));
        assert_eq!(label_hash(""), 0xCBF2_9CE4_8422_2325);
    }

    #[test]
    fn results_do_not_depend_on_threads() {
        let bar = ProgressBar::hidden();
        let f = |i: usize| Ok(derive_seed(9, &[i as u64]));
        let one = run_indexed(17, 1, &bar, f).expect("1 thread");
        let four = run_indexed(17, 4, &bar, f).expect("4 threads");
        assert_eq!(one, four);
        assert_eq!(one.len(), 17);
        let err = run_indexed(5, 2, &bar, |i| {
            if i >= 3 {
                Err(SimError::Invalid(format!("task {i}")))
            } else {
                Ok(i)
            }
        })
        .expect_err("fails");
        assert!(err.to_string().contains("task 3") || err.to_string().contains("did not run"));
    }
}
