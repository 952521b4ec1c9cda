//! The offline memory planner: liveness in steps, then TFLite Micro's greedy-by-size placement
//! (largest buffer first, each at the lowest 16-aligned offset that no buffer live at the same
//! time occupies). The kernel scratch is one more buffer, live at every step.

use xalign_core::model::format::ALIGN;

/// An arena buffer and the steps it is live (0 = graph inputs written, n + 1 = node n runs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Buffer {
    /// Tensor id.
    pub id: usize,
    /// Bytes.
    pub bytes: usize,
    /// First step.
    pub first: usize,
    /// Last step (inclusive).
    pub last: usize,
}

/// A placement.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Plan {
    /// Offset per buffer, in the order given.
    pub offsets: Vec<usize>,
    /// Scratch offset.
    pub scratch_offset: usize,
    /// Arena bytes (16-aligned).
    pub arena_bytes: usize,
    /// The liveness lower bound: the largest sum of (16-aligned) simultaneously live buffers
    /// plus the scratch, and the step where it is reached.
    pub lower_bound: (usize, usize),
}

fn align(v: usize) -> usize {
    v.div_ceil(ALIGN) * ALIGN
}

/// Places `buffers` and a `scratch` live over steps `0..=last_step`.
pub fn plan(buffers: &[Buffer], scratch: usize, last_step: usize) -> Plan {
    let mut all: Vec<Buffer> = buffers.to_vec();
    all.push(Buffer {
        id: usize::MAX,
        bytes: scratch,
        first: 0,
        last: last_step,
    });
    let mut order: Vec<usize> = (0..all.len()).collect();
    // Largest first; ties by first use, then id, so the plan is deterministic.
    order.sort_by_key(|&i| (std::cmp::Reverse(align(all[i].bytes)), all[i].first, i));
    let mut offsets = vec![0usize; all.len()];
    let mut placed: Vec<usize> = Vec::new();
    for &i in &order {
        let b = all[i];
        let size = align(b.bytes);
        // Occupied ranges of buffers live at the same time, sorted by offset.
        let mut busy: Vec<(usize, usize)> = placed
            .iter()
            .filter(|&&j| all[j].first <= b.last && b.first <= all[j].last)
            .map(|&j| (offsets[j], offsets[j] + align(all[j].bytes)))
            .collect();
        busy.sort();
        let mut at = 0;
        for (s, e) in busy {
            if size == 0 || at + size <= s {
                break;
            }
            at = at.max(e);
        }
        offsets[i] = at;
        placed.push(i);
    }
    let arena_bytes = all
        .iter()
        .zip(&offsets)
        .map(|(b, &o)| o + align(b.bytes))
        .max()
        .unwrap_or(0);
    let lower_bound = (0..=last_step)
        .map(|s| {
            let live: usize = all
                .iter()
                .filter(|b| b.first <= s && s <= b.last)
                .map(|b| align(b.bytes))
                .sum();
            (live, s)
        })
        .max()
        .unwrap_or((0, 0));
    let scratch_offset = offsets.pop().unwrap_or(0);
    Plan {
        offsets,
        scratch_offset,
        arena_bytes,
        lower_bound,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_chain_reuses_memory_and_reaches_the_bound() {
        // x → a → b → y: at most two live at once.
        let bufs = [
            Buffer {
                id: 0,
                bytes: 100,
                first: 0,
                last: 1,
            },
            Buffer {
                id: 1,
                bytes: 200,
                first: 1,
                last: 2,
            },
            Buffer {
                id: 2,
                bytes: 200,
                first: 2,
                last: 3,
            },
            Buffer {
                id: 3,
                bytes: 100,
                first: 3,
                last: 4,
            },
        ];
        let p = plan(&bufs, 32, 4);
        assert_eq!(p.lower_bound.0, 208 + 208 + 32);
        assert_eq!(p.arena_bytes, p.lower_bound.0);
        // Simultaneously live buffers never overlap.
        for (i, a) in bufs.iter().enumerate() {
            for (j, b) in bufs.iter().enumerate().skip(i + 1) {
                if a.first <= b.last && b.first <= a.last {
                    let (oa, ob) = (p.offsets[i], p.offsets[j]);
                    assert!(oa + align(a.bytes) <= ob || ob + align(b.bytes) <= oa);
                }
            }
        }
    }
}
