//! Drive epochs of one connection (the protocol crate's "Drive epochs"): the trial numbers
//! `drive.seq` from its tick and starts over every trial; the link stamps each drive with an
//! epoch raised whenever `seq` does not increase, and maps the robot's acks back.

/// Drive epochs of one connection (see the protocol crate's "Drive epochs").
#[derive(Debug, Default, Clone, Copy)]
pub struct DriveEpoch {
    epoch: u32,
    last_seq: Option<u32>,
}

impl DriveEpoch {
    /// The epoch for a drive with the trial's `seq`: raised when `seq` does not increase.
    pub fn stamp(&mut self, seq: u32) -> u32 {
        if self.last_seq.is_some_and(|l| seq <= l) {
            self.epoch = self.epoch.wrapping_add(1);
        }
        self.last_seq = Some(seq);
        self.epoch
    }

    /// The trial's view of an ack: its seq if it is of the current epoch, else 0 (none).
    pub fn ack(&self, ack_epoch: u32, ack_seq: u32) -> u32 {
        if ack_epoch == self.epoch && self.last_seq.is_some() {
            ack_seq
        } else {
            0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_new_trial_raises_the_epoch_and_old_acks_count_as_none() {
        let mut e = DriveEpoch::default();
        assert_eq!(e.ack(0, 5), 0, "no drive sent yet");
        assert_eq!((e.stamp(1), e.stamp(2), e.stamp(3)), (0, 0, 0));
        assert_eq!(e.ack(0, 3), 3);
        // the next trial starts over at seq 1
        assert_eq!(e.stamp(1), 1);
        assert_eq!(e.ack(0, 3), 0, "an ack of the previous trial is no ack");
        assert_eq!(e.ack(1, 1), 1);
        assert_eq!(e.stamp(1), 2, "a repeated seq is a new epoch too");
    }
}
