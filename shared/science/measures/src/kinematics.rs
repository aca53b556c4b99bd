//! Speed from recorded positions: a zero-phase low-pass (a second-order Butterworth run
//! forward and backward, so a fourth-order magnitude response and no lag), then central
//! differences. Differentiating raw 1 kHz positions would turn the encoders' quantisation
//! into jerk; the 10 Hz default is SPARC's own cut-off, above the 1–5 Hz of handwriting.

use biquad::{Biquad, Coefficients, DirectForm2Transposed, Q_BUTTERWORTH_F64, ToHertz, Type};

/// The low-pass applied to positions before they are differentiated.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FilterParams {
    /// The cut-off, Hz; none at or above the Nyquist frequency (the data is then used as is).
    pub cutoff_hz: f64,
}

impl Default for FilterParams {
    fn default() -> Self {
        FilterParams { cutoff_hz: 10.0 }
    }
}

/// `x` low-passed forward and backward, each end padded with its odd reflection of
/// ⌈3·fs/fc⌉ samples, so that the filter starts settled: scipy's
/// `filtfilt(b, a, x, padtype="odd", padlen=min(ceil(3*fs/fc), len(x)-1))` with
/// `butter(2, fc, fs=fs)` (docs/measures.md; scipy's default padlen of 9 gives other figures).
pub fn zero_phase_lowpass(x: &[f64], fs: f64, p: &FilterParams) -> Vec<f64> {
    let Ok(coeffs) = Coefficients::<f64>::from_params(
        Type::LowPass,
        fs.hz(),
        p.cutoff_hz.hz(),
        Q_BUTTERWORTH_F64,
    ) else {
        return x.to_vec();
    };
    if x.len() < 2 || p.cutoff_hz >= fs / 2.0 {
        return x.to_vec();
    }
    // Three time constants of the cut-off, as far as the data reaches.
    let pad = ((3.0 * fs / p.cutoff_hz).ceil() as usize).min(x.len() - 1);
    let (a, b) = (x[0], x[x.len() - 1]);
    let mut y: Vec<f64> = (1..=pad)
        .rev()
        .map(|i| 2.0 * a - x[i])
        .chain(x.iter().copied())
        .chain((1..=pad).map(|i| 2.0 * b - x[x.len() - 1 - i]))
        .collect();
    let settle = (3.0 * fs / p.cutoff_hz).ceil() as usize;
    for _ in 0..2 {
        let mut f = DirectForm2Transposed::<f64>::new(coeffs);
        // Settled at the first value: run it on that value until its state holds it.
        let start = y[0];
        for _ in 0..settle {
            f.run(start);
        }
        for v in y.iter_mut() {
            *v = f.run(*v);
        }
        y.reverse();
    }
    y[pad..pad + x.len()].to_vec()
}

/// The pen's speed (cm/s) at each of `positions` (cm), sampled at `fs` Hz: central
/// differences of the filtered positions (one-sided at the ends).
pub fn speed(positions: &[[f64; 2]], fs: f64, p: &FilterParams) -> Vec<f64> {
    let n = positions.len();
    if n < 2 {
        return vec![0.0; n];
    }
    let xs: Vec<f64> = positions.iter().map(|q| q[0]).collect();
    let ys: Vec<f64> = positions.iter().map(|q| q[1]).collect();
    let (xs, ys) = (
        zero_phase_lowpass(&xs, fs, p),
        zero_phase_lowpass(&ys, fs, p),
    );
    (0..n)
        .map(|i| {
            let (lo, hi) = (i.saturating_sub(1), (i + 1).min(n - 1));
            let dt = (hi - lo) as f64 / fs;
            ((xs[hi] - xs[lo]).powi(2) + (ys[hi] - ys[lo]).powi(2)).sqrt() / dt
        })
        .collect()
}

/// The length of the filtered path, cm.
pub fn path_length(positions: &[[f64; 2]], fs: f64, p: &FilterParams) -> f64 {
    let xs: Vec<f64> = positions.iter().map(|q| q[0]).collect();
    let ys: Vec<f64> = positions.iter().map(|q| q[1]).collect();
    let (xs, ys) = (
        zero_phase_lowpass(&xs, fs, p),
        zero_phase_lowpass(&ys, fs, p),
    );
    xs.windows(2)
        .zip(ys.windows(2))
        .map(|(x, y)| ((x[1] - x[0]).powi(2) + (y[1] - y[0]).powi(2)).sqrt())
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn a_slow_movement_passes_unchanged_and_a_fast_tremor_is_removed() {
        let fs = 1000.0;
        let p = FilterParams::default();
        let slow: Vec<f64> = (0..3000)
            .map(|i| (2.0 * PI * 1.0 * i as f64 / fs).sin())
            .collect();
        let y = zero_phase_lowpass(&slow, fs, &p);
        // 1 Hz through a 10 Hz zero-phase Butterworth: no lag, gain within 1e-4, ends too.
        let worst = slow
            .iter()
            .zip(&y)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(worst < 2e-3, "{worst}");
        let fast: Vec<f64> = (0..3000)
            .map(|i| (2.0 * PI * 60.0 * i as f64 / fs).sin())
            .collect();
        let y = zero_phase_lowpass(&fast, fs, &p);
        let rms = (y[500..2500].iter().map(|v| v * v).sum::<f64>() / 2000.0).sqrt();
        // 60 Hz, 2.6 octaves above the cut-off, four poles: below 1e-3 of its amplitude.
        assert!(rms < 1e-3, "{rms}");
    }

    #[test]
    fn the_speed_of_a_circle_traced_at_a_constant_rate() {
        // Radius 3 cm, one turn in 4 s: 4.712 cm/s everywhere, a path of 18.85 cm.
        let fs = 1000.0;
        let pos: Vec<[f64; 2]> = (0..=4000)
            .map(|i| {
                let a = 2.0 * PI * i as f64 / 4000.0;
                [3.0 * a.cos(), 3.0 * a.sin()]
            })
            .collect();
        let p = FilterParams::default();
        let v = speed(&pos, fs, &p);
        let want = 2.0 * PI * 3.0 / 4.0;
        for s in &v[200..3800] {
            assert!((s - want).abs() < 1e-3 * want, "{s}");
        }
        let l = path_length(&pos, fs, &p);
        assert!((l - 2.0 * PI * 3.0).abs() < 0.01, "{l}");
    }
}
