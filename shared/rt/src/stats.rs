//! Loop timing statistics in preallocated histograms: recording never allocates.

use ar3n_msg::Percentiles;
use hdrhistogram::Histogram;

/// A latency histogram in nanoseconds, 1 ns to 10 s at three significant digits.
pub struct Histo(Histogram<u64>);

impl Default for Histo {
    fn default() -> Self {
        Histo(Histogram::new_with_bounds(1, 10_000_000_000, 3).expect("static bounds are valid"))
    }
}

impl Histo {
    #[inline]
    pub fn record(&mut self, ns: u64) {
        self.0.saturating_record(ns.max(1));
    }

    pub fn percentiles(&self) -> Percentiles {
        let h = &self.0;
        if h.is_empty() {
            return Percentiles::default();
        }
        Percentiles {
            count: h.len(),
            p50: h.value_at_quantile(0.5),
            p99: h.value_at_quantile(0.99),
            p999: h.value_at_quantile(0.999),
            max: h.max(),
        }
    }
}

/// Timing of one loop: wake latency, period jitter, compute time, and an optional
/// end-to-end latency (the servo's state-to-command).
#[derive(Default)]
pub struct LoopStats {
    pub wake_latency: Histo,
    pub period_jitter: Histo,
    pub compute: Histo,
    pub latency: Histo,
    pub cycles: u64,
    pub overruns: u64,
    pub faults: u64,
    last_wake_ns: Option<u64>,
}

impl LoopStats {
    /// Records a wake-up: its latency after the deadline and its distance from one period
    /// after the previous wake-up.
    #[inline]
    pub fn wake(&mut self, latency_ns: u64, woke_ns: u64, period_ns: u64) {
        self.cycles += 1;
        self.wake_latency.record(latency_ns);
        if let Some(prev) = self.last_wake_ns {
            let dt = woke_ns.saturating_sub(prev);
            self.period_jitter.record(dt.abs_diff(period_ns));
        }
        self.last_wake_ns = Some(woke_ns);
    }
}

/// A plain, serialisable summary of percentiles.
pub fn describe(p: &Percentiles) -> String {
    format!(
        "p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs (n = {})",
        p.p50 as f64 / 1e3,
        p.p99 as f64 / 1e3,
        p.p999 as f64 / 1e3,
        p.max as f64 / 1e3,
        p.count
    )
}

/// Publishes a daemon's [`ar3n_msg::LoopStatus`] once a second, and writes the final one
/// to the run directory at exit so `ar3n up` can report it.
pub struct StatusReporter {
    publisher: ar3n_msg::Pub<ar3n_msg::LoopStatus>,
    granted: crate::RtGranted,
    seq: u64,
    last_t_ns: u64,
    last_cycles: u64,
    rate_hz: f64,
}

impl StatusReporter {
    pub fn new(publisher: ar3n_msg::Pub<ar3n_msg::LoopStatus>, granted: crate::RtGranted) -> Self {
        StatusReporter {
            publisher,
            granted,
            seq: 0,
            last_t_ns: ar3n_msg::monotonic_ns(),
            last_cycles: 0,
            rate_hz: 0.0,
        }
    }

    pub fn snapshot(&self, now_ns: u64, stats: &LoopStats) -> ar3n_msg::LoopStatus {
        ar3n_msg::LoopStatus {
            seq: self.seq,
            t_ns: now_ns,
            pid: std::process::id(),
            fifo_priority: self.granted.fifo_priority as u32,
            cycles: stats.cycles,
            rate_hz: self.rate_hz,
            overruns: stats.overruns,
            faults: stats.faults,
            memory_locked: self.granted.memory_locked as u32,
            cpu_plus_one: self.granted.cpu.map_or(0, |c| c as u32 + 1),
            wake_latency: stats.wake_latency.percentiles(),
            period_jitter: stats.period_jitter.percentiles(),
            compute: stats.compute.percentiles(),
            latency: stats.latency.percentiles(),
        }
    }

    pub fn set_granted(&mut self, granted: crate::RtGranted) {
        self.granted = granted;
    }

    pub fn published(&self) -> u64 {
        self.seq
    }

    /// Publishes when a second has passed since the last report. Allocation-free.
    #[inline]
    pub fn maybe_publish(&mut self, now_ns: u64, stats: &LoopStats) {
        let dt = now_ns.saturating_sub(self.last_t_ns);
        if dt < 1_000_000_000 {
            return;
        }
        self.rate_hz = (stats.cycles - self.last_cycles) as f64 * 1e9 / dt as f64;
        self.last_cycles = stats.cycles;
        self.last_t_ns = now_ns;
        self.seq += 1;
        let _ = self.publisher.send_copy(self.snapshot(now_ns, stats));
    }

    /// Writes the final status as JSON to `<run_dir>/<daemon>-stats.json`.
    pub fn write_final(&self, run_dir: &std::path::Path, daemon: &str, stats: &LoopStats) {
        let s = self.snapshot(ar3n_msg::monotonic_ns(), stats);
        let file = run_dir.join(format!("{daemon}-stats.json"));
        let text = serde_json::to_string_pretty(&s).expect("plain numbers serialise");
        if let Err(e) = std::fs::write(&file, text) {
            tracing::warn!("cannot write {}: {e}", file.display());
        }
    }
}
