//! A deterministic open-addressing hash table from packed coordinate keys to rows.
//!
//! Linear probing over 16-byte slots (key and row side by side, so one probe is one cache
//! line access), capacity a power of two at least twice the number of keys, and a
//! Fibonacci (multiplicative) hash whose top bits pick the slot. There is no random state:
//! the same keys always give the same table.

const EMPTY: u64 = u64::MAX; // never a valid key, see `coords::pack`

#[derive(Clone, Copy)]
#[repr(C, align(16))]
struct Slot {
    key: u64,
    row: u32,
}

#[derive(Clone)]
pub(crate) struct CoordHash {
    slots: Vec<Slot>,
    mask: usize,
    shift: u32,
}

impl CoordHash {
    /// A table of `keys[i] -> i`. Keys must be unique.
    pub(crate) fn build(keys: &[u64]) -> Self {
        let cap = (keys.len() * 2).next_power_of_two().max(16);
        let mut slots = vec![
            Slot {
                key: EMPTY,
                row: u32::MAX
            };
            cap
        ];
        let mask = cap - 1;
        let shift = 64 - cap.trailing_zeros();
        for (row, &key) in keys.iter().enumerate() {
            let mut i = slot_of(key, shift);
            while slots[i].key != EMPTY {
                i = (i + 1) & mask;
            }
            slots[i] = Slot { key, row: row as u32 };
        }
        Self { slots, mask, shift }
    }

    /// The row of `key`, if present.
    #[inline]
    pub(crate) fn get(&self, key: u64) -> Option<u32> {
        let mut i = slot_of(key, self.shift);
        loop {
            // SAFETY: `i` is always masked to `self.slots.len() - 1`.
            let s = unsafe { self.slots.get_unchecked(i) };
            if s.key == key {
                return Some(s.row);
            }
            if s.key == EMPTY {
                return None;
            }
            i = (i + 1) & self.mask;
        }
    }
}

#[inline]
fn slot_of(key: u64, shift: u32) -> usize {
    (key.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> shift) as usize
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_every_key_and_no_other() {
        let keys: Vec<u64> = (0..1000u64).map(|k| k * 7919 + 3).collect();
        let h = CoordHash::build(&keys);
        for (i, &k) in keys.iter().enumerate() {
            assert_eq!(h.get(k), Some(i as u32));
            assert_eq!(h.get(k + 1), None);
        }
    }
}
