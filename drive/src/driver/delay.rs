//! A fixed delay of an axis's commands by whole cycles: the driver holds a fast axis (a CiA 402
//! CSP drive reaches a target two cycles after it is written, an Elmo table row three or more)
//! back to the formation's lag, so that every wheel of every robot moves in step with the
//! tracking law's model. A pure value, no allocation.

use crate::ledger::RowCommand;

/// The most cycles an axis can be held back.
pub const MAX_DELAY_CYCLES: usize = 8;

/// The commands of the last `cycles` cycles, oldest first out.
#[derive(Debug, Clone, Copy)]
pub struct Delay {
    ring: [RowCommand; MAX_DELAY_CYCLES],
    cycles: usize,
    next: usize,
}

impl Delay {
    /// A delay of `cycles` (at most [`MAX_DELAY_CYCLES`]; more are clamped), holding until it
    /// has been fed that many commands.
    pub fn new(cycles: usize) -> Self {
        Delay { ring: [RowCommand::Hold; MAX_DELAY_CYCLES], cycles: cycles.min(MAX_DELAY_CYCLES), next: 0 }
    }

    /// The delay (cycles).
    pub fn cycles(&self) -> usize {
        self.cycles
    }

    /// Forgets every command: the next `cycles` outputs hold.
    pub fn clear(&mut self) {
        self.ring = [RowCommand::Hold; MAX_DELAY_CYCLES];
        self.next = 0;
    }

    /// Feeds this cycle's command; returns the one of `cycles` cycles ago (this one if 0).
    pub fn push(&mut self, command: RowCommand) -> RowCommand {
        if self.cycles == 0 {
            return command;
        }
        let out = self.ring[self.next];
        self.ring[self.next] = command;
        self.next = (self.next + 1) % self.cycles;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_come_out_the_set_number_of_cycles_later() {
        for cycles in 0..=MAX_DELAY_CYCLES {
            let mut d = Delay::new(cycles);
            let out: Vec<RowCommand> = (0..20).map(|k| d.push(RowCommand::Position(k as f64))).collect();
            for (k, o) in out.iter().enumerate() {
                let expected = if k < cycles { RowCommand::Hold } else { RowCommand::Position((k - cycles) as f64) };
                assert_eq!(*o, expected, "delay {cycles}, cycle {k}");
            }
        }
        assert_eq!(Delay::new(99).cycles(), MAX_DELAY_CYCLES);
    }

    #[test]
    fn cleared_it_holds_again() {
        let mut d = Delay::new(2);
        d.push(RowCommand::Step(1.0));
        d.push(RowCommand::Step(2.0));
        d.clear();
        assert_eq!(d.push(RowCommand::Step(3.0)), RowCommand::Hold);
        assert_eq!(d.push(RowCommand::Step(4.0)), RowCommand::Hold);
        assert_eq!(d.push(RowCommand::Step(5.0)), RowCommand::Step(3.0));
    }
}
