//! One trial's recording: samples in tick order, every tick that never arrived counted as a
//! gap with its reason. Port-free: the recorder feeds it what it receives.

use crate::{Batch, Sample, TrialKey};

/// Why ticks are missing.
pub const LOST: &str = "samples lost before the recorder read them (subscriber overflow)";
pub const RESTARTED: &str = "the recorder was not running (killed or restarted)";
pub const END: &str = "the trial's last samples never reached the recorder";

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrialRecorder {
    key: TrialKey,
    next: u64,
    resumed: bool,
    gap_ticks: u64,
}

impl TrialRecorder {
    /// `recorded_through`: the last tick already in the database (a restarted recorder).
    pub fn new(key: TrialKey, recorded_through: Option<u64>) -> TrialRecorder {
        TrialRecorder {
            key,
            next: recorded_through.map_or(0, |t| t + 1),
            resumed: recorded_through.is_some(),
            gap_ticks: 0,
        }
    }

    pub fn key(&self) -> TrialKey {
        self.key
    }

    /// Ticks counted as gaps so far.
    pub fn gap_ticks(&self) -> u64 {
        self.gap_ticks
    }

    /// The sample of `tick`; ticks skipped since the last one become a gap. A tick already
    /// recorded (a repeat) is ignored.
    pub fn sample(&mut self, batch: &mut Batch, tick: u64, s: Sample) {
        if tick < self.next {
            return;
        }
        if tick > self.next {
            let why = if self.resumed { RESTARTED } else { LOST };
            self.gap(batch, tick - self.next, why);
        }
        self.resumed = false;
        batch.sample(self.key, tick, s);
        self.next = tick + 1;
    }

    /// The trial ran `ticks` ticks: any after the last received are a gap.
    pub fn finish(&mut self, batch: &mut Batch, ticks: u64) {
        if ticks > self.next {
            let why = if self.resumed { RESTARTED } else { END };
            self.gap(batch, ticks - self.next, why);
            self.next = ticks;
        }
    }

    fn gap(&mut self, batch: &mut Batch, n: u64, why: &'static str) {
        batch.gap(self.key, self.next, n, why);
        self.gap_ticks += n;
    }
}
