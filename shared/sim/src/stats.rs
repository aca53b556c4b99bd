//! The statistics of the simulated comparison: confidence intervals and Welch's t-test.

use serde::Serialize;
use statrs::distribution::{ContinuousCDF, StudentsT};

/// Sample mean and unbiased variance; `None` below two values.
fn mean_var(xs: &[f64]) -> Option<(f64, f64)> {
    if xs.len() < 2 {
        return None;
    }
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0);
    Some((mean, var))
}

/// A mean with its two-sided Student-t confidence interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MeanCi {
    pub mean: f64,
    pub sd: f64,
    pub n: usize,
    /// Half-width of the interval: mean ± half_width.
    pub half_width: f64,
    pub level: f64,
}

/// `level` (e.g. 0.95) interval of the mean of `xs`; `None` below two values.
pub fn mean_ci(xs: &[f64], level: f64) -> Option<MeanCi> {
    let (mean, var) = mean_var(xs)?;
    let n = xs.len();
    let t = StudentsT::new(0.0, 1.0, (n - 1) as f64)
        .ok()?
        .inverse_cdf(0.5 + level / 2.0);
    Some(MeanCi {
        mean,
        sd: var.sqrt(),
        n,
        half_width: t * (var / n as f64).sqrt(),
        level,
    })
}

/// Welch's unequal-variance t-test of mean(a) − mean(b).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Welch {
    pub t: f64,
    /// Welch–Satterthwaite degrees of freedom.
    pub df: f64,
    /// Two-sided p-value.
    pub p: f64,
    pub n_a: usize,
    pub n_b: usize,
}

/// `None` if either sample has fewer than two values or both have zero variance.
pub fn welch(a: &[f64], b: &[f64]) -> Option<Welch> {
    let (ma, va) = mean_var(a)?;
    let (mb, vb) = mean_var(b)?;
    let (sa, sb) = (va / a.len() as f64, vb / b.len() as f64);
    let se2 = sa + sb;
    if se2 <= 0.0 {
        return None;
    }
    let t = (ma - mb) / se2.sqrt();
    let df = se2 * se2 / (sa * sa / (a.len() as f64 - 1.0) + sb * sb / (b.len() as f64 - 1.0));
    let dist = StudentsT::new(0.0, 1.0, df).ok()?;
    let p = 2.0 * dist.cdf(-t.abs());
    Some(Welch {
        t,
        df,
        p,
        n_a: a.len(),
        n_b: b.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) {
        assert!((a - b).abs() <= tol, "{a} vs {b}");
    }

    /// Reference values from scipy 1.17.1 (`ttest_ind(equal_var=False)`, `t.ppf`).
    #[test]
    fn welch_matches_scipy() {
        let w = welch(&[2., 3., 5., 7., 11.], &[1., 3., 6., 7., 10.]).unwrap();
        close(w.p, 0.9310669385, 1e-9);
        close(w.df, 7.9968267064, 1e-9);
        let x: Vec<f64> = (1..=5).map(f64::from).collect();
        let y: Vec<f64> = (1..=5).map(|i| 2.0 * i as f64).collect();
        let w = welch(&x, &y).unwrap();
        close(w.p, 0.1075311949, 1e-9);
        close(w.df, 5.8823529412, 1e-9);
        let s1 = [
            27.5, 21.0, 19.0, 23.6, 17.0, 17.9, 16.9, 20.1, 21.9, 22.6, 23.1, 19.6, 19.0, 21.7,
            21.4,
        ];
        let s2 = [
            27.1, 22.0, 20.8, 23.4, 23.4, 23.5, 25.8, 22.0, 24.8, 20.2, 21.9, 22.1, 22.9, 20.5,
            24.4,
        ];
        let w = welch(&s1, &s2).unwrap();
        close(w.t, -2.4553563983, 1e-9);
        close(w.p, 0.0213780015, 1e-9);
        close(w.df, 24.9885292902, 1e-9);
    }

    #[test]
    fn ci_uses_student_quantiles() {
        // n = 5 → df 4, t.ppf(0.975, 4) = 2.7764451052.
        let xs = [1.0, 2.0, 3.0, 4.0, 5.0];
        let ci = mean_ci(&xs, 0.95).unwrap();
        close(ci.mean, 3.0, 1e-12);
        close(ci.half_width, 2.7764451052 * (2.5f64 / 5.0).sqrt(), 1e-9);
        // n = 10 → df 9: 2.2621571628.
        let xs: Vec<f64> = (0..10).map(f64::from).collect();
        let ci = mean_ci(&xs, 0.95).unwrap();
        close(ci.half_width / (ci.sd / 10f64.sqrt()), 2.2621571628, 1e-9);
    }

    #[test]
    fn degenerate_samples_have_no_test() {
        assert!(welch(&[1.0], &[1.0, 2.0]).is_none());
        assert!(welch(&[1.0, 1.0], &[2.0, 2.0]).is_none());
        assert!(mean_ci(&[1.0], 0.95).is_none());
    }
}
