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
