//! What each screen is sent, from [`Live`]: the console everything an operator may see,
//! the patient display only the shape, the pen and the session's phase. A client gets the
//! samples it has not had (at most [`MAX_BATCH`] a message: one that fell behind skips
//! ahead rather than queueing), and the trial only when it changed.

use crate::bridge::{Live, SampleView};
use ar3n_msg::{Daemon, SessionPhase, monotonic_ns};
use serde_json::{Value, json};

/// Samples in one message at most (6 s at 100 Hz).
pub const MAX_BATCH: usize = 600;

/// Which screen a client is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Screen {
    Patient,
    Console,
}

/// What a client has had.
#[derive(Debug, Default)]
pub struct Cursor {
    last_seq: u64,
    trial_version: u64,
    /// When the statuses last went (the console gets them twice a second).
    status_ns: u64,
    /// The task state's sequence number last sent.
    task_seq: u64,
    started: bool,
}

/// The workstation's clocks now: the page turns a state's monotonic time into its own
/// (wall) time with them, so latency is measured on one clock.
fn clock() -> Value {
    let wall_ms = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64() * 1e3);
    json!({"mono_ms": monotonic_ns() as f64 / 1e6, "wall_ms": wall_ms})
}

fn round(x: f64, places: i32) -> f64 {
    let f = 10f64.powi(places);
    (x * f).round() / f
}

/// The next message for a client, `None` when it has nothing new.
pub fn message(live: &Live, screen: Screen, cur: &mut Cursor) -> Option<String> {
    let now = monotonic_ns();
    let newest = live.samples.back().map_or(0, |s| s.seq);
    // A restarted servo counts from 1 again.
    if newest < cur.last_seq {
        cur.last_seq = 0;
    }
    let fresh: Vec<&SampleView> = live
        .samples
        .iter()
        .filter(|s| s.seq > cur.last_seq)
        .collect();
    let fresh = &fresh[fresh.len().saturating_sub(MAX_BATCH)..];
    let trial_changed = live.trial_version != cur.trial_version;
    let status_due = screen == Screen::Console && now.saturating_sub(cur.status_ns) >= 500_000_000;
    let task_seq = live.task.map_or(0, |t| t.seq);
    if fresh.is_empty() && !trial_changed && !status_due && task_seq == cur.task_seq && cur.started
    {
        return None;
    }
    cur.started = true;
    cur.task_seq = task_seq;
    let blinded = live.trial.as_ref().is_some_and(|t| t.blinded);
    let mut m = json!({ "clock": clock(), "task": task(live, screen, now) });
    m["samples"] = fresh
        .iter()
        .map(|s| sample(s, screen, blinded))
        .collect::<Vec<_>>()
        .into();
    if trial_changed {
        m["trial"] = match (&live.trial, screen) {
            (None, _) => Value::Null,
            (Some(t), Screen::Console) => serde_json::to_value(t).unwrap_or(Value::Null),
            (Some(t), Screen::Patient) => json!({
                "trial_id": t.trial_id, "session_id": t.session_id, "phase": t.phase,
                "points": t.points,
            }),
        };
        cur.trial_version = live.trial_version;
    }
    if screen == Screen::Console && (status_due || cur.status_ns == 0) {
        m["health"] = health(live, now);
        m["policy"] = policy(live);
        m["stop"] = serde_json::to_value(live.stop).unwrap_or(Value::Null);
        cur.status_ns = now;
    }
    if let Some(s) = fresh.last() {
        cur.last_seq = s.seq;
    }
    Some(m.to_string())
}

/// `[seq, trial, t_ms, x, y]` for the patient; the console adds the target, the error, κ
/// (null in a blinded trial), |force| and the flags.
fn sample(s: &SampleView, screen: Screen, blinded: bool) -> Value {
    let t_ms = round(s.state_t_ns as f64 / 1e6, 3);
    let (x, y) = (round(s.position[0], 4), round(s.position[1], 4));
    match screen {
        Screen::Patient => json!([s.seq, s.trial_id, t_ms, x, y]),
        Screen::Console => json!([
            s.seq,
            s.trial_id,
            t_ms,
            x,
            y,
            round(s.target[0], 4),
            round(s.target[1], 4),
            round(s.error_cm, 4),
            if blinded {
                Value::Null
            } else {
                round(s.kappa, 4).into()
            },
            round(s.force_n, 4),
            s.flags
        ]),
    }
}

fn task(live: &Live, screen: Screen, now: u64) -> Value {
    let Some(t) = &live.task else {
        return json!({"phase": "unknown"});
    };
    let phase = t.phase().map_or("unknown", SessionPhase::name);
    let left_ms = match t.until_ns {
        0 => Value::Null,
        u => (u.saturating_sub(now) / 1_000_000).into(),
    };
    let mut v = json!({
        "phase": phase, "left_ms": left_ms, "trial_id": t.trial_id, "trials": t.trials,
        "ended": t.ended, "instructions": t.instructions.as_str(),
    });
    if screen == Screen::Console {
        v["interrupted"] = t.interrupted.into();
        v["operated"] = (t.operated != 0).into();
        v["origin"] = t.origin.as_str().into();
        v["message"] = t.message.as_str().into();
        v["age_ms"] = (now.saturating_sub(t.t_ns) / 1_000_000).into();
    }
    v
}

/// The daemons as `ar3n status` shows them: rate, overruns, faults, the loop's p99s, CPU.
fn health(live: &Live, now: u64) -> Value {
    live.health
        .iter()
        .map(|h| {
            let name = h.daemon.name();
            match &h.status {
                None => json!({"daemon": name, "seen": false}),
                Some(s) => json!({
                    "daemon": name,
                    "seen": true,
                    "age_s": round(now.saturating_sub(s.t_ns) as f64 / 1e9, 1),
                    "pid": s.pid,
                    "rate_hz": round(s.rate_hz, 1),
                    "cycles": s.cycles,
                    "overruns": s.overruns,
                    "faults": s.faults,
                    "restarts": h.restarts,
                    "fifo": s.fifo_priority,
                    "locked": s.memory_locked != 0,
                    "wake_p99_us": round(s.wake_latency.p99 as f64 / 1e3, 1),
                    "latency_p99_us": round(s.latency.p99 as f64 / 1e3, 1),
                    "cpu_pct": match s.uptime_ns {
                        0 => 0.0,
                        u => round(100.0 * s.cpu_ns as f64 / u as f64, 2),
                    },
                    "web": h.daemon == Daemon::Web,
                }),
            }
        })
        .collect::<Vec<_>>()
        .into()
}

fn policy(live: &Live) -> Value {
    match &live.policy {
        None => Value::Null,
        Some(p) => json!({
            "active_id": p.active_id,
            "active_path": p.active_path.as_str(),
            "swaps": p.swaps,
            "rejected": p.rejected,
            "last_error": p.last_error.as_str(),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ar3n_msg::ServoTelemetry;

    fn running_blinded_trial(live: &mut Live) {
        let pts: Vec<[f64; 2]> = (0..10).map(|i| [i as f64, 0.0]).collect();
        live.on_trial(&crate::bridge::tests::blinded_trial(&pts, 2));
        for seq in 1..=50 {
            // SAFETY: every field is an integer or a float, for which all-zero bytes are valid.
            let mut s: ServoTelemetry = unsafe { std::mem::zeroed() };
            s.seq = seq;
            s.state_t_ns = seq * 1_000_000;
            s.trial_id = 2;
            s.kappa = 0.35;
            s.force = [0.3, 0.4];
            live.on_telemetry(&s);
        }
    }

    #[test]
    fn the_patient_gets_the_pen_and_the_shape_never_the_assistance() {
        let mut live = Live::default();
        running_blinded_trial(&mut live);
        let mut cur = Cursor::default();
        let m = message(&live, Screen::Patient, &mut cur).unwrap();
        let v: Value = serde_json::from_str(&m).unwrap();
        // Read without the clock, whose times may hold any digits ("mono_ms": 9469840.579…
        // holds "0.5").
        let mut rest = v.clone();
        rest.as_object_mut().unwrap().remove("clock");
        let rest = rest.to_string();
        for hidden in ["0.35", "const", "blinded", "assistance", "0.5", "health"] {
            assert!(!rest.contains(hidden), "`{hidden}` in {m}");
        }
        assert_eq!(v["samples"].as_array().unwrap().len(), 5);
        assert_eq!(v["trial"]["points"].as_array().unwrap().len(), 10);
        // Nothing new: nothing sent.
        assert!(message(&live, Screen::Patient, &mut cur).is_none());
    }

    #[test]
    fn the_console_gets_force_and_error_but_no_kappa_in_a_blinded_trial() {
        let mut live = Live::default();
        running_blinded_trial(&mut live);
        let mut cur = Cursor::default();
        let v: Value =
            serde_json::from_str(&message(&live, Screen::Console, &mut cur).unwrap()).unwrap();
        let s = &v["samples"][0];
        assert_eq!(s[8], Value::Null);
        assert_eq!(s[9], 0.5);
        assert_eq!(v["trial"]["assistance"], "blinded");
        assert_eq!(v["health"].as_array().unwrap().len(), Daemon::ALL.len());
        assert!(!v.to_string().contains("0.35"), "{v}");
    }
}
