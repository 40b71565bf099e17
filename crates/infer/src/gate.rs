//! The insertion decision of `docs/SPEC.md` §7: insert only after N consecutive "in" estimates.

/// Counts consecutive "in" estimates; opens at `required` of them (2 by default: §6.2.2 shows
/// it drops wrong insertions below 1 %).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InsertGate {
    required: usize,
    streak: usize,
}

impl Default for InsertGate {
    fn default() -> Self {
        Self::new(2)
    }
}

impl InsertGate {
    /// A gate that needs `required` (at least 1) consecutive "in" estimates.
    pub fn new(required: usize) -> Self {
        Self {
            required: required.max(1),
            streak: 0,
        }
    }

    /// Feeds one decision; returns whether the gate is open now. An "out" (or an invalid
    /// estimate, fed as `false`) closes it again.
    pub fn update(&mut self, inside: bool) -> bool {
        self.streak = if inside { self.streak + 1 } else { 0 };
        self.is_open()
    }

    /// Whether the last `required` decisions were all "in".
    pub fn is_open(&self) -> bool {
        self.streak >= self.required
    }

    /// Forgets the history (e.g. after a retreat).
    pub fn reset(&mut self) {
        self.streak = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn opens_after_n_consecutive_ins_and_closes_on_an_out() {
        let mut gate = InsertGate::default();
        assert!(!gate.update(true));
        assert!(gate.update(true));
        assert!(gate.update(true));
        assert!(!gate.update(false));
        assert!(!gate.update(true));
        assert!(gate.update(true));
        gate.reset();
        assert!(!gate.is_open());
        let mut one = InsertGate::new(0);
        assert!(one.update(true));
    }
}
