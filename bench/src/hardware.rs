//! The machine: what it is (CPU model, cores, load) and what its memory streams, measured in the
//! same run as everything else.

use std::hint::black_box;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::stats::median;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Machine {
    pub cpu_model: String,
    /// CPUs this process may use.
    pub cpus: usize,
    /// `/proc/loadavg` (1, 5, 15 minutes).
    pub load_average: Option<[f64; 3]>,
    pub kernel: Option<String>,
}

pub fn load_average() -> Option<[f64; 3]> {
    let text = std::fs::read_to_string("/proc/loadavg").ok()?;
    let mut it = text.split_whitespace().map(|v| v.parse::<f64>().ok());
    Some([it.next()??, it.next()??, it.next()??])
}

pub fn machine() -> Machine {
    let cpu_model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into());
    Machine {
        cpu_model,
        cpus: std::thread::available_parallelism().map_or(1, |n| n.get()),
        load_average: load_average(),
        kernel: std::fs::read_to_string("/proc/sys/kernel/osrelease")
            .ok()
            .map(|s| s.trim().to_string()),
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Bandwidth {
    /// The best pass: what the memory can stream (a bound should not be pessimistic).
    pub gb_per_s: f64,
    pub median_gb_per_s: f64,
    pub bytes: usize,
    pub threads: usize,
    pub reps: usize,
    pub what: String,
}

/// Sums a slice with eight independent accumulators so that the loop is bound by loads, not by
/// the latency of one addition chain.
fn sum_words(words: &[u64]) -> u64 {
    let mut acc = [0u64; 8];
    let chunks = words.chunks_exact(8);
    let rest = chunks.remainder();
    for c in chunks {
        for (a, w) in acc.iter_mut().zip(c) {
            *a = a.wrapping_add(*w);
        }
    }
    let mut total = rest.iter().fold(0u64, |s, w| s.wrapping_add(*w));
    for a in acc {
        total = total.wrapping_add(a);
    }
    total
}

/// Streaming-read bandwidth: `threads` threads each sum their share of a `bytes` buffer (far
/// larger than the caches); the best and the median of `reps` passes after one untimed pass.
pub fn stream_read(bytes: usize, threads: usize, reps: usize) -> Bandwidth {
    let words = bytes / 8;
    // Distinct values: pages are really committed and the sum cannot be folded away.
    let buf: Vec<u64> = (0..words as u64).collect();
    let share = words.div_ceil(threads.max(1));
    let pass = || {
        std::thread::scope(|s| {
            let handles: Vec<_> = buf
                .chunks(share)
                .map(|part| s.spawn(move || sum_words(black_box(part))))
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().expect("summing thread"))
                .fold(0u64, u64::wrapping_add)
        })
    };
    black_box(pass());
    let mut rates = Vec::with_capacity(reps);
    for _ in 0..reps.max(1) {
        let t0 = Instant::now();
        black_box(pass());
        rates.push((words * 8) as f64 / t0.elapsed().as_secs_f64() / 1e9);
    }
    Bandwidth {
        gb_per_s: rates.iter().copied().fold(0.0, f64::max),
        median_gb_per_s: median(&rates).unwrap_or(0.0),
        bytes: words * 8,
        threads,
        reps: reps.max(1),
        what: format!(
            "best of {} passes: {threads} threads summing u64 words of one {} MiB buffer",
            reps.max(1),
            (words * 8) >> 20
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn word_sums_are_exact_with_a_remainder() {
        let v: Vec<u64> = (1..=21).collect();
        assert_eq!(sum_words(&v), 21 * 22 / 2);
        assert_eq!(sum_words(&[u64::MAX, 2]), 1, "wrapping");
    }

    #[test]
    fn bandwidth_of_a_small_buffer_is_positive_and_described() {
        let b = stream_read(1 << 20, 2, 2);
        assert!(b.gb_per_s > 0.0 && b.gb_per_s.is_finite());
        assert_eq!(b.bytes, 1 << 20);
        assert!(b.what.contains("2 threads"), "{}", b.what);
    }
}
