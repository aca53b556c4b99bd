//! What the store records and returns: a run, a trial, a tick (`Sample`), a gain, a
//! summary, the keys of its rows, a batch of the recorder's writes and a trial's
//! completeness.

use crate::Interruption;

/// A run of the system: one `ar3n up` or study session, whose trials it holds.
#[derive(Debug, Clone, PartialEq)]
pub struct RunInfo {
    pub started_unix_ms: i64,
    pub software_version: String,
    pub instance: String,
    /// The whole configuration in effect, as TOML.
    pub config_toml: String,
    /// Unique per run: a recorder restarted during the run finds its run by it.
    pub uid: Option<String>,
    /// The study subject the run is a session of.
    pub subject: Option<SubjectKey>,
}

/// A trial as the task announced it.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialInfo {
    /// The session's id (trial ids count from 1 in each session).
    pub session: u64,
    pub trial_id: u64,
    pub name: String,
    pub shape: String,
    pub assistance: String,
    pub patient_seed: u64,
    /// Its assistance is a study arm's (exports mask it until unblinding).
    pub blinded: bool,
}

/// One recorded tick (the one type of it: the servo's telemetry and the offline runner
/// each convert to it).
pub use ar3n_types::Sample;

/// One policy gain.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gain {
    pub seq: u64,
    pub t_ns: u64,
    pub kappa: f64,
    pub policy_id: u64,
    /// The online layer's factor on the policy's gain (1: off).
    pub scale: f64,
}

/// A trial's end.
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    pub interrupted: bool,
    pub interruption: Option<Interruption>,
    /// The summary's JSON could be read (false: `json` is what came, unreadable, and the
    /// row holds what the trial-end message's typed fields said).
    pub readable: bool,
    /// Ticks the trial ran (what a complete recording holds).
    pub ticks: u64,
    pub json: String,
    /// The trial as its summary describes it: replaces what was known when its row was made
    /// (the topics carry the shape, not the protocol's name for the trial).
    pub info: Option<TrialInfo>,
}

/// Keys of rows this store made.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct RunKey(pub i64);
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct TrialKey(pub i64);
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct SubjectKey(pub i64);
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct StudyKey(pub i64);

/// What one transaction writes; filled between commits (the recorder: every ~100 ms).
#[derive(Debug, Default)]
pub struct Batch {
    pub(crate) samples: Vec<(TrialKey, u64, Sample)>,
    pub(crate) gains: Vec<(RunKey, Gain)>,
    pub(crate) gaps: Vec<(TrialKey, u64, u64, crate::GapReason)>,
    pub(crate) swaps: Vec<(RunKey, u64, u64)>,
}

impl Batch {
    pub fn sample(&mut self, trial: TrialKey, tick: u64, s: Sample) {
        self.samples.push((trial, tick, s));
    }
    pub fn gain(&mut self, run: RunKey, g: Gain) {
        self.gains.push((run, g));
    }
    /// `ticks` ticks from `first_tick` on were never recorded, for `reason`.
    pub fn gap(&mut self, trial: TrialKey, first_tick: u64, ticks: u64, reason: crate::GapReason) {
        self.gaps.push((trial, first_tick, ticks, reason));
    }
    pub fn policy_swap(&mut self, run: RunKey, t_ns: u64, policy_id: u64) {
        self.swaps.push((run, t_ns, policy_id));
    }
    /// Samples waiting in the batch.
    pub fn samples(&self) -> usize {
        self.samples.len()
    }

    /// Replaces the batch's samples by gaps with `reason` (one per run of consecutive
    /// ticks): what a recorder that cannot write keeps instead of growing without end.
    /// Returns the ticks turned into gaps.
    pub fn samples_to_gaps(&mut self, reason: crate::GapReason) -> u64 {
        let mut samples = std::mem::take(&mut self.samples);
        samples.sort_by_key(|(t, tick, _)| (t.0, *tick));
        let mut n = 0;
        let mut i = 0;
        while i < samples.len() {
            let (trial, first, _) = samples[i];
            let mut j = i + 1;
            while j < samples.len()
                && samples[j].0 == trial
                && samples[j].1 == first + (j - i) as u64
            {
                j += 1;
            }
            self.gap(trial, first, (j - i) as u64, reason);
            n += (j - i) as u64;
            i = j;
        }
        n
    }

    pub fn len(&self) -> usize {
        self.samples.len() + self.gains.len() + self.gaps.len() + self.swaps.len()
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// How much of a trial is in the database.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Completeness {
    pub samples: u64,
    pub gap_ticks: u64,
    /// The ticks the trial ran, once its summary is in.
    pub ticks: Option<u64>,
    /// The trial keeps every `sample_every`-th tick (1: every tick).
    pub sample_every: u64,
}

impl Completeness {
    /// Every tick recorded, or counted as a gap; in a trial kept at every k-th tick, every
    /// k-th tick recorded.
    pub fn accounted(&self) -> bool {
        match self.sample_every {
            0 | 1 => self.ticks == Some(self.samples + self.gap_ticks),
            k => self.ticks.map(|t| t.div_ceil(k)) == Some(self.samples) && self.gap_ticks == 0,
        }
    }
}
