//! The patient's own force at every tick, recovered from the recorded motion: the
//! dynamics inverted (the core's semi-implicit Euler step, solved for the force), the
//! device's applied force taken away, and the rest expressed in the path frame the patient
//! saw — replayed through the core's own tracker, so the frame is the one the patient's
//! model used, tick for tick.

use crate::IdentError;
use ar3n_core::{Config, Shape, Tracker, Vec2};
use ar3n_types::Sample;

/// One tick's patient force and error, in the path frame at x_d.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameForce {
    /// Ticks from the trial's start.
    pub tick: u64,
    /// The patient's force along the tangent and the normal, N.
    pub f: [f64; 2],
    /// x_d − x along the tangent and the normal, cm.
    pub e: [f64; 2],
}

/// The patient's force at every tick of one trial but the first and the last (their
/// velocity or acceleration needs a neighbour). `samples` are the trial's `(tick, sample)`,
/// every tick from its start, each `applied` the force of the step from its tick to the
/// next (as the offline runner records it); a missing tick ends the recovery with an error
/// naming it, since a stroke across a gap has no acceleration.
pub fn patient_forces(
    samples: &[(u64, Sample)],
    shape: &Shape,
    cfg: &Config,
) -> Result<Vec<FrameForce>, IdentError> {
    let dt = 1.0 / cfg.env.physics_hz as f64;
    if samples.len() < 3 {
        return Err(IdentError::TooShort {
            ticks: samples.len(),
        });
    }
    if samples[0].0 != 0 {
        return Err(IdentError::NotEveryTick {
            after: None,
            next: samples[0].0,
        });
    }
    for w in samples.windows(2) {
        if w[1].0 != w[0].0 + 1 {
            return Err(IdentError::NotEveryTick {
                after: Some(w[0].0),
                next: w[1].0,
            });
        }
    }
    let samples: Vec<Sample> = samples.iter().map(|s| s.1).collect();
    let m = cfg.dynamics.mass_kg;
    let b = cfg.dynamics.damping_n_s_per_m;
    let pos = |s: &Sample| Vec2::new(s.position[0], s.position[1]);
    let mut tracker = Tracker::new(&cfg.tracking);
    let mut out = Vec::with_capacity(samples.len());
    let mut v_prev = Vec2::zeros();
    for k in 0..samples.len() - 1 {
        let x = pos(&samples[k]);
        let proj = tracker.update(&shape.path, x);
        // The step from k to k + 1 ran on x_k, v_k: v_{k+1} = (x_{k+1} − x_k)/dt.
        let v_next = (pos(&samples[k + 1]) - x) / dt;
        if k > 0 {
            // accel (cm/s²) = (F − v·b/100)·100/m, so F = accel·m/100 + v·b/100 (N).
            let accel = (v_next - v_prev) / dt;
            let total = accel * (m / 100.0) + v_prev * (b / 100.0);
            let applied = Vec2::new(samples[k].applied[0], samples[k].applied[1]);
            let p = total - applied;
            let e = proj.point - x;
            out.push(FrameForce {
                tick: k as u64,
                f: [p.dot(&proj.tangent), p.dot(&proj.normal)],
                e: [e.dot(&proj.tangent), e.dot(&proj.normal)],
            });
        }
        v_prev = v_next;
    }
    if out
        .iter()
        .any(|f| !(f.f.iter().chain(&f.e)).all(|v| v.is_finite()))
    {
        return Err(IdentError::NotFinite);
    }
    Ok(out)
}
