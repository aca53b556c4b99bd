//! What `ar3n up` prints: where the console is, the trials' summaries, the loops' timing.

use ar3n_msg::{Daemon, LoopStatus};
use ar3n_session::TrialSummary;
use ar3n_system::read_stats;
use std::path::Path;

/// Where `ar3n-web` serves, as it wrote it.
pub fn print_web_addresses(run_dir: &Path) {
    if let Ok(addr) = std::fs::read_to_string(run_dir.join("web.addr")) {
        let addr = addr.trim();
        eprintln!("console: http://{addr}/console   patient display: http://{addr}/patient");
    }
}

pub fn print_summaries(summaries: &Path) {
    let text = std::fs::read_to_string(summaries).unwrap_or_default();
    let rows: Vec<TrialSummary> = text
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    println!("\nTrial summaries ({}):", summaries.display());
    println!(
        "{:>3} {:<18} {:<13} {:<11} {:>6} {:>9} {:>9} {:>9} {:>11} {:>12} {:>6}",
        "#",
        "trial",
        "shape",
        "assistance",
        "done",
        "mean e cm",
        "rms e cm",
        "max e cm",
        "mean |u| N",
        "reward/step",
        "lost"
    );
    for s in &rows {
        let m = &s.metrics;
        println!(
            "{:>3} {:<18} {:<13} {:<11} {:>6} {:>9.4} {:>9.4} {:>9.4} {:>11.4} {:>12.4} {:>6}",
            s.index + 1,
            s.trial.chars().take(18).collect::<String>(),
            s.shape.chars().take(13).collect::<String>(),
            s.shown_assistance(),
            if s.interrupted {
                "intr"
            } else if m.completed {
                "yes"
            } else {
                "time"
            },
            m.mean_error_cm,
            m.rms_error_cm,
            m.max_error_cm,
            m.mean_force_n,
            m.mean_reward,
            s.lost_ticks
        );
    }
    if rows.is_empty() {
        println!("    (no trial finished)");
    }
}

pub fn print_timing(run_dir: &Path) {
    println!("\nLoop timing (µs: p50 / p99 / p99.9 / max):");
    for d in Daemon::ALL {
        if let Some(s) = read_stats(run_dir, d) {
            print_loop(d, &s);
        }
    }
}

fn print_loop(d: Daemon, s: &LoopStatus) {
    let p = |x: &ar3n_msg::Percentiles| {
        format!(
            "{:.0} / {:.0} / {:.0} / {:.0}",
            x.p50 as f64 / 1e3,
            x.p99 as f64 / 1e3,
            x.p999 as f64 / 1e3,
            x.max as f64 / 1e3
        )
    };
    println!(
        "  {d:<8} {} cycles, {} overruns, {} faults, fifo {}, cpu {}, memory locked {}, CPU use {:.1} %",
        s.cycles,
        s.overruns,
        s.faults,
        s.fifo_priority,
        if s.cpu_plus_one == 0 {
            "any".to_string()
        } else {
            (s.cpu_plus_one - 1).to_string()
        },
        s.memory_locked == 1,
        100.0 * s.cpu_ns as f64 / s.uptime_ns.max(1) as f64
    );
    if d == Daemon::Policy {
        // Event-driven, not periodic: no period jitter; its latency is history to gain.
        println!(
            "          wake latency {}; inference {}",
            p(&s.wake_latency),
            p(&s.compute)
        );
        println!("          history-to-gain {}", p(&s.latency));
        return;
    }
    println!(
        "          wake latency {}; period jitter {}; compute {}",
        p(&s.wake_latency),
        p(&s.period_jitter),
        p(&s.compute)
    );
    if s.latency.count > 0 {
        let what = match d {
            Daemon::Recorder => "sample-to-commit",
            _ => "state-to-command",
        };
        println!("          {what} {}", p(&s.latency));
    }
}
