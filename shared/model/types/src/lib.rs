//! The vocabulary the model, the messages, the policy files and the tools share.
//!
//! Each concept has its one owner here, below every other crate, so that the core model
//! (no IPC), the message crate (no model) and the policy loader (no IPC, no model) agree
//! by construction instead of by a check at start-up.

mod fault;
pub use fault::Fault;

use serde::Serialize;
use std::fmt;
use std::str::FromStr;

/// Length of the error history, the policy's input: the paper's n = 25 samples at 50 Hz
/// (0.5 s). The messages, the policy files and the environment all use this one value.
pub const HISTORY_LEN: usize = 25;

/// Most resampled points a trial's path may have: what one trial message carries (819 cm
/// at the default 0.2 cm spacing). The core refuses longer paths when a shape is built,
/// so a shape that loads is a shape the live system can run.
pub const MAX_PATH_SAMPLES: usize = 4096;

/// How a trial, or an episode of the simulator, is assisted.
///
/// The error-reduction zone and gain, and the proportional law's ρ, are parameters of the
/// model (`[assist]` in the configuration); a mode may carry its own (`er:0.7`,
/// `tunnel:0.5`, `fade:0.5:0.8`), so that one study compares settings on the same
/// patients, each an arm of its own.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Assistance {
    /// No assistance.
    None,
    /// The rule-based error-reduction controller the paper compares against, with the
    /// configured dead band (`assist.er_zone_cm`).
    ErrorReduction,
    /// Error reduction with its own dead band, cm (`er:Z`).
    ErrorReductionZone(f64),
    /// The proportional law with a constant κ in [0, 1].
    Constant(f64),
    /// The proportional law with the policy's κ.
    Policy,
    /// The proportional law with a κ adapted from one trial to the next (Emken, Benitez &
    /// Reinkensmeyer 2007, J NeuroEng Rehabil 4:8): κ ← f·κ + g·ē, bounded, where ē is the
    /// last trial's mean error. The trial message carries the κ the task chose.
    Emken,
    /// A virtual tunnel of half-width W cm (`tunnel:W`): no force within W of the path,
    /// beyond it a spring of ER's gain from the tunnel's wall (continuous at the wall, where
    /// ER's force steps).
    Tunnel(f64),
    /// A fading schedule (`fade:K0:R`): the proportional law at κ = K0·Rⁿ on the n-th
    /// earlier uninterrupted trial of the same schedule in the session (from n = 0).
    Fade { start: f64, ratio: f64 },
}

/// The widest dead band or tunnel a mode may name, cm: beyond it nothing on a 10 cm shape
/// is ever assisted (a typo, `er:70`).
pub const MAX_BAND_CM: f64 = 10.0;

impl Assistance {
    /// The name sessions, the command line and the summaries use: `none`, `er`, `er:Z`,
    /// `const:K`, `policy`, `emken`, `tunnel:W`, `fade:K0:R`.
    pub fn label(&self) -> String {
        self.to_string()
    }

    /// The κ a constant mode sets (0 for the others).
    pub fn kappa(&self) -> f64 {
        match self {
            Assistance::Constant(k) => *k,
            _ => 0.0,
        }
    }

    /// The code carried by the trial message.
    pub fn wire_code(&self) -> u32 {
        match self {
            Assistance::None => 0,
            Assistance::ErrorReduction => 1,
            Assistance::Constant(_) => 2,
            Assistance::Policy => 3,
            Assistance::Emken => 4,
            Assistance::ErrorReductionZone(_) => 5,
            Assistance::Tunnel(_) => 6,
            Assistance::Fade { .. } => 7,
        }
    }

    /// The mode's own parameters as the trial message carries them (0 where it has none).
    pub fn wire_params(&self) -> [f64; 2] {
        match *self {
            Assistance::ErrorReductionZone(z) => [z, 0.0],
            Assistance::Tunnel(w) => [w, 0.0],
            Assistance::Fade { start, ratio } => [start, ratio],
            _ => [0.0; 2],
        }
    }

    /// The mode from a trial message's code, κ and parameters; `None` for a code no sender
    /// writes, a κ outside [0, 1] for a mode whose κ the message carries (a constant,
    /// Emken's, a schedule's), or parameters outside the mode's range.
    pub fn from_wire(code: u32, kappa: f64, params: [f64; 2]) -> Option<Assistance> {
        let unit = |x: f64| (0.0..=1.0).contains(&x);
        let band = |x: f64| (0.0..=MAX_BAND_CM).contains(&x);
        let [p, q] = params;
        match code {
            0 => Some(Assistance::None),
            1 => Some(Assistance::ErrorReduction),
            2 if unit(kappa) => Some(Assistance::Constant(kappa)),
            3 => Some(Assistance::Policy),
            4 if unit(kappa) => Some(Assistance::Emken),
            5 if band(p) => Some(Assistance::ErrorReductionZone(p)),
            6 if band(p) => Some(Assistance::Tunnel(p)),
            7 if unit(kappa) && unit(p) && unit(q) => Some(Assistance::Fade { start: p, ratio: q }),
            _ => None,
        }
    }
}

impl fmt::Display for Assistance {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Assistance::None => f.write_str("none"),
            Assistance::ErrorReduction => f.write_str("er"),
            Assistance::ErrorReductionZone(z) => write!(f, "er:{z}"),
            Assistance::Constant(k) => write!(f, "const:{k}"),
            Assistance::Policy => f.write_str("policy"),
            Assistance::Emken => f.write_str("emken"),
            Assistance::Tunnel(w) => write!(f, "tunnel:{w}"),
            Assistance::Fade { start, ratio } => write!(f, "fade:{start}:{ratio}"),
        }
    }
}

/// Why an assistance mode did not parse.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AssistanceError {
    #[error(
        "unknown assistance `{0}`: use `none`, `er`, `er:Z` (a dead band of Z cm), `const:K` with \
         0 ≤ K ≤ 1, `policy`, `emken`, `tunnel:W` (a tunnel of W cm) or `fade:K0:R` (κ from K0, \
         times R each trial)"
    )]
    Unknown(String),
    #[error("assistance `{spec}`: the gain must be a number between 0 and 1, got `{value}`")]
    BadGain { spec: String, value: String },
    #[error(
        "assistance `{spec}`: the band must be a number of cm between 0 and {MAX_BAND_CM}, got `{value}`"
    )]
    BadBand { spec: String, value: String },
    #[error(
        "assistance `{spec}`: a fading schedule is `fade:K0:R`, its start κ K0 and its ratio per \
         trial R each between 0 and 1"
    )]
    BadFade { spec: String },
}

impl FromStr for Assistance {
    type Err = AssistanceError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        // `+ 0.0` turns −0 into 0: stored and read back it would be 0, another label.
        let number = |v: &str, lo: f64, hi: f64| {
            v.parse::<f64>()
                .ok()
                .filter(|x| x.is_finite() && (lo..=hi).contains(x))
                .map(|x| x + 0.0)
        };
        let band = |v: &str, make: fn(f64) -> Assistance| {
            number(v, 0.0, MAX_BAND_CM)
                .map(make)
                .ok_or_else(|| AssistanceError::BadBand {
                    spec: s.to_owned(),
                    value: v.to_owned(),
                })
        };
        match s {
            "none" => return Ok(Assistance::None),
            "er" => return Ok(Assistance::ErrorReduction),
            "policy" => return Ok(Assistance::Policy),
            "emken" => return Ok(Assistance::Emken),
            _ => {}
        }
        let Some((mode, rest)) = s.split_once(':') else {
            return Err(AssistanceError::Unknown(s.to_owned()));
        };
        match mode {
            "const" => number(rest, 0.0, 1.0)
                .map(Assistance::Constant)
                .ok_or_else(|| AssistanceError::BadGain {
                    spec: s.to_owned(),
                    value: rest.to_owned(),
                }),
            "er" => band(rest, Assistance::ErrorReductionZone),
            "tunnel" => band(rest, Assistance::Tunnel),
            "fade" => rest
                .split_once(':')
                .and_then(|(k, r)| Some((number(k, 0.0, 1.0)?, number(r, 0.0, 1.0)?)))
                .map(|(start, ratio)| Assistance::Fade { start, ratio })
                .ok_or_else(|| AssistanceError::BadFade { spec: s.to_owned() }),
            _ => Err(AssistanceError::Unknown(s.to_owned())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn modes_parse_print_and_cross_the_wire() {
        for s in [
            "none",
            "er",
            "const:0.5",
            "const:0",
            "const:1",
            "policy",
            "emken",
            "er:0.7",
            "er:0",
            "tunnel:0.5",
            "fade:0.5:0.8",
            "fade:1:0",
        ] {
            let a: Assistance = s.parse().unwrap();
            assert_eq!(a.to_string(), s);
            assert_eq!(
                Assistance::from_wire(a.wire_code(), a.kappa(), a.wire_params()),
                Some(a)
            );
        }
        for bad in [
            "er:-1",
            "er:70",
            "tunnel:",
            "fade:0.5",
            "fade:1.5:0.5",
            "fade:0.5:2",
        ] {
            let e = bad.parse::<Assistance>().unwrap_err().to_string();
            assert!(e.contains(bad), "{bad}: {e}");
        }
        assert!(
            "pid:3"
                .parse::<Assistance>()
                .unwrap_err()
                .to_string()
                .contains("tunnel:W")
        );
        assert_eq!(
            "const:1.5".parse::<Assistance>(),
            Err(AssistanceError::BadGain {
                spec: "const:1.5".into(),
                value: "1.5".into()
            })
        );
        assert!(matches!(
            "const:NaN".parse::<Assistance>(),
            Err(AssistanceError::BadGain { .. })
        ));
        assert_eq!(
            "pid".parse::<Assistance>(),
            Err(AssistanceError::Unknown("pid".into()))
        );
        let none = [0.0; 2];
        assert_eq!(Assistance::from_wire(2, f64::NAN, none), None);
        assert_eq!(Assistance::from_wire(4, 1.5, none), None);
        assert_eq!(Assistance::from_wire(4, 0.4, none), Some(Assistance::Emken));
        assert_eq!(Assistance::from_wire(5, 0.0, [f64::NAN, 0.0]), None);
        assert_eq!(Assistance::from_wire(7, 0.4, [0.5, 1.5]), None);
        assert_eq!(Assistance::from_wire(9, 0.0, none), None);
    }
}

/// One recorded 1 kHz tick: what the servo did in one cycle, as the recorder stores it
/// (`ServoTelemetry::sample`) and the offline environment records it (`Env::take_ticks`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    pub t_ns: u64,
    pub position: [f64; 2],
    pub desired: [f64; 2],
    pub error_cm: f64,
    pub progress_cm: f64,
    pub kappa: f64,
    /// Commanded by the servo, N.
    pub force: [f64; 2],
    /// Applied by the device (after its clamp and expiry), N.
    pub applied: [f64; 2],
    pub flags: u32,
    pub fault: u32,
}
