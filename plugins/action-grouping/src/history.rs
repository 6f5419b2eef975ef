//! The bounded history buffer of past decisions (H = 16 in the paper), emptied when full (the
//! paper's history reset) or, as an option, kept as a sliding window.

use std::collections::VecDeque;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HistoryMode {
    /// When the buffer holds H entries and another arrives, empty it first (the paper's rule).
    Reset,
    /// When full, drop the oldest entry.
    Sliding,
}

/// One past decision: its index since the episode began and the token it executed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Entry {
    pub step: i64,
    pub token: i64,
}

#[derive(Debug, Clone)]
pub struct History {
    capacity: usize,
    mode: HistoryMode,
    entries: VecDeque<Entry>,
    next_step: i64,
}

impl History {
    pub fn new(capacity: usize, mode: HistoryMode) -> History {
        History {
            capacity,
            mode,
            entries: VecDeque::with_capacity(capacity),
            next_step: 0,
        }
    }

    /// Records one decision. Returns true when the reset rule emptied the buffer first.
    ///
    /// With capacity H the buffer shown to the policy therefore holds 0, 1, …, H entries, then
    /// 1, 2, …, H again (reset) or stays at H (sliding): the policy always sees at most H steps.
    pub fn push(&mut self, token: i64) -> bool {
        let mut was_reset = false;
        if self.entries.len() == self.capacity {
            match self.mode {
                HistoryMode::Reset => {
                    self.entries.clear();
                    was_reset = true;
                }
                HistoryMode::Sliding => {
                    self.entries.pop_front();
                }
            }
        }
        self.entries.push_back(Entry {
            step: self.next_step,
            token,
        });
        self.next_step += 1;
        was_reset
    }

    pub fn clear(&mut self) {
        self.entries.clear();
        self.next_step = 0;
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    pub fn entries(&self) -> impl Iterator<Item = &Entry> {
        self.entries.iter()
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn steps(h: &History) -> Vec<i64> {
        h.entries().map(|e| e.step).collect()
    }

    #[test]
    fn reset_when_full_versus_sliding() {
        let mut reset = History::new(3, HistoryMode::Reset);
        let mut sliding = History::new(3, HistoryMode::Sliding);
        let mut resets = Vec::new();
        let mut seen_reset = Vec::new();
        let mut seen_sliding = Vec::new();
        for t in 0..7 {
            resets.push(reset.push(t));
            sliding.push(t);
            seen_reset.push(steps(&reset));
            seen_sliding.push(steps(&sliding));
        }
        assert_eq!(
            seen_reset,
            vec![
                vec![0],
                vec![0, 1],
                vec![0, 1, 2],
                vec![3],
                vec![3, 4],
                vec![3, 4, 5],
                vec![6]
            ]
        );
        assert_eq!(resets, vec![false, false, false, true, false, false, true]);
        assert_eq!(
            seen_sliding,
            vec![
                vec![0],
                vec![0, 1],
                vec![0, 1, 2],
                vec![1, 2, 3],
                vec![2, 3, 4],
                vec![3, 4, 5],
                vec![4, 5, 6]
            ]
        );
        reset.clear();
        assert!(reset.is_empty());
        reset.push(9);
        assert_eq!(steps(&reset), vec![0], "steps restart with the episode");
    }

    proptest::proptest! {
        #[test]
        fn never_more_than_capacity(cap in 1usize..20, n in 0usize..100, sliding in proptest::bool::ANY) {
            let mode = if sliding { HistoryMode::Sliding } else { HistoryMode::Reset };
            let mut h = History::new(cap, mode);
            for t in 0..n as i64 {
                h.push(t);
                proptest::prop_assert!(h.len() <= cap && !h.is_empty());
                // The newest entry is always the last decision, and steps are consecutive.
                let s = steps(&h);
                proptest::prop_assert_eq!(*s.last().unwrap(), t);
                proptest::prop_assert!(s.windows(2).all(|w| w[1] == w[0] + 1));
                if !sliding {
                    proptest::prop_assert_eq!(h.len(), (t as usize % cap) + 1);
                }
            }
        }
    }
}
