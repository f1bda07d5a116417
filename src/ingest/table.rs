//! One accumulator per step, shared by the CSV and JSON readers.

use super::error::IngestError;
use crate::calib::axis::Axis;
use crate::calib::steps::StepAccumulator;
use std::collections::HashMap;
use std::collections::hash_map::Entry;

/// A session with more distinct (axis, rate) pairs than this is not a rate-table session; the
/// cap keeps a hostile upload from growing memory one accumulator per row.
pub const MAX_STEPS: usize = 65_536;

pub(crate) struct StepEntry {
    pub axis: Axis,
    pub rate_dps: f64,
    /// Where the step first appears, for messages about the step as a whole.
    pub first_line: u64,
    pub accumulator: StepAccumulator,
}

/// Steps in order of first appearance; a step that appears again later is pooled into its
/// first entry.
#[derive(Default)]
pub(crate) struct StepTable {
    index: HashMap<(Axis, u64), usize>,
    entries: Vec<StepEntry>,
}

/// `-0.0` and `0.0` are the same commanded rate.
#[inline]
pub(crate) fn rate_key(rate_dps: f64) -> u64 {
    (rate_dps + 0.0).to_bits()
}

impl StepTable {
    /// The slot of the step `(axis, rate_dps)`, created empty on first sight at `line`.
    pub fn slot(&mut self, axis: Axis, rate_dps: f64, line: u64) -> Result<usize, IngestError> {
        let vacant = match self.index.entry((axis, rate_key(rate_dps))) {
            Entry::Occupied(occupied) => return Ok(*occupied.get()),
            Entry::Vacant(vacant) => vacant,
        };
        let slot = self.entries.len();
        if slot == MAX_STEPS {
            return Err(IngestError::TooManySteps {
                line,
                limit: MAX_STEPS,
            });
        }
        vacant.insert(slot);
        self.entries.push(StepEntry {
            axis,
            rate_dps: rate_dps + 0.0,
            first_line: line,
            accumulator: StepAccumulator::new(),
        });
        Ok(slot)
    }

    /// Whether the step `(axis, rate_dps)` has a slot.
    pub fn contains(&self, axis: Axis, rate_dps: f64) -> bool {
        self.index.contains_key(&(axis, rate_key(rate_dps)))
    }

    /// Adds a step read elsewhere, which this table must not hold yet, after its steps.
    pub fn insert_new(&mut self, entry: StepEntry) -> Result<(), IngestError> {
        let slot = self.slot(entry.axis, entry.rate_dps, entry.first_line)?;
        debug_assert_eq!(self.entries[slot].accumulator.count(), 0);
        self.entries[slot] = entry;
        Ok(())
    }

    #[inline]
    pub fn accumulator(&mut self, slot: usize) -> &mut StepAccumulator {
        &mut self.entries[slot].accumulator
    }

    pub fn into_entries(self) -> Vec<StepEntry> {
        self.entries
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_axis_and_rate_share_a_slot_and_negative_zero_is_zero() {
        let mut table = StepTable::default();
        let a = table.slot(Axis::X, 10.0, 2).unwrap();
        let b = table.slot(Axis::Y, 10.0, 3).unwrap();
        let c = table.slot(Axis::X, 10.0, 9).unwrap();
        let z = table.slot(Axis::Z, -0.0, 10).unwrap();
        let z2 = table.slot(Axis::Z, 0.0, 11).unwrap();
        assert_eq!(a, c);
        assert_ne!(a, b);
        assert_eq!(z, z2);
        let entries = table.into_entries();
        assert_eq!(entries[a].first_line, 2);
        assert_eq!(entries[z].rate_dps.to_bits(), 0.0f64.to_bits());
    }
}
