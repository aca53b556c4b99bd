//! `bench.md`: the bench's figures as the tables of docs/PERFORMANCE.md.

use super::{Quantiles, Report};
use ar3n_system::bench::RtResult;
use std::fmt::Write as _;

pub(super) fn markdown(r: &Report) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "## `ar3n bench` run\n");
    let _ = writeln!(s, "Machine: {}.\n", r.machine.line());
    loop_timing(&mut s, &r.rt);
    policy(&mut s, r);
    environment_and_training(&mut s, r);
    s
}

fn row(s: &mut String, name: &str, r: &Quantiles) {
    let _ = writeln!(
        s,
        "| {name} | {:.0} | {:.0} | {:.0} | {:.0} | {} |",
        r.p50, r.p99, r.p999, r.max, r.count
    );
}

/// The loops beside cyclictest, and their ratio.
fn loop_timing(s: &mut String, rt: &RtResult) {
    let _ = writeln!(
        s,
        "### Loop timing beside cyclictest ({:.0} s, FIFO {}, 1 ms)\n",
        rt.seconds, rt.fifo_priority
    );
    let _ = writeln!(
        s,
        "The system ran policy trials on the Lissajous shape while `cyclictest --mlockall --smp \
         --priority={} --interval=1000 --distance=0` ran on every CPU. Servo: SCHED_FIFO {}, memory \
         locked {}.\n",
        rt.fifo_priority,
        if rt.servo_fifo > 0 {
            rt.servo_fifo.to_string()
        } else {
            "refused".into()
        },
        rt.memory_locked
    );
    let _ = writeln!(s, "| loop (µs) | p50 | p99 | p99.9 | max | samples |");
    let _ = writeln!(s, "| --- | --- | --- | --- | --- | --- |");
    match &rt.cyclictest {
        Ok(cpus) => {
            for (i, c) in cpus.iter().enumerate() {
                row(s, &format!("cyclictest CPU {i} (wake latency)"), c);
            }
        }
        Err(e) => {
            let _ = writeln!(s, "| cyclictest: {e} | | | | | |");
        }
    }
    for (name, x) in &rt.rows {
        row(s, name, x);
    }
    let _ = writeln!(
        s,
        "\nDevice overruns {}; servo overruns {}, faults {}.",
        rt.device_overruns, rt.servo_overruns, rt.servo_faults
    );
    if let Ok(cpus) = &rt.cyclictest
        && let Some(worst) = cpus.iter().map(|c| c.p999).reduce(f64::max)
        && worst > 0.0
    {
        let jitter = rt
            .rows
            .iter()
            .find(|(n, _)| n == "servo period jitter")
            .map_or(0.0, |x| x.1.p999);
        let _ = writeln!(
            s,
            "Servo period jitter p99.9 / cyclictest's worst CPU p99.9: {:.2}.",
            jitter / worst
        );
    }
}

/// Inference alone, hot-swaps, loading.
fn policy(s: &mut String, r: &Report) {
    let rt = &r.rt;
    let mut sw = rt.swaps_ms.clone();
    sw.sort_by(f64::total_cmp);
    let _ = writeln!(s, "\n### Policy\n");
    let _ = writeln!(s, "| measure | p50 | p99 | p99.9 | max | n |");
    let _ = writeln!(s, "| --- | --- | --- | --- | --- | --- |");
    let i = &r.inference_us;
    let _ = writeln!(
        s,
        "| inference alone, µs (mean {:.1}) | {:.1} | {:.1} | {:.1} | {:.0} | {} |",
        r.inference_mean_us, i.p50, i.p99, i.p999, i.max, i.count
    );
    if sw.is_empty() {
        let _ = writeln!(s, "| hot-swap: no swap completed | | | | | |");
    } else {
        let q = |f: f64| sw[((sw.len() - 1) as f64 * f).round() as usize];
        let _ = writeln!(
            s,
            "| hot-swap, file renamed in → first gain from it, ms | {:.1} | {:.1} | — | {:.1} | {} |",
            q(0.5),
            q(0.99),
            sw[sw.len() - 1],
            sw.len()
        );
    }
    for f in &rt.swap_failures {
        let _ = writeln!(s, "\nFailed: {f}");
    }
    let _ = writeln!(
        s,
        "\nLoading and validating the policy file: {:.1} ms.",
        r.load_validate_ms
    );
}

fn environment_and_training(s: &mut String, r: &Report) {
    let _ = writeln!(s, "\n### Environment and training\n");
    let _ = writeln!(s, "| measure | value |");
    let _ = writeln!(s, "| --- | --- |");
    let _ = writeln!(
        s,
        "| environment steps/s (proportional law, κ 0.5, Lissajous) | {:.0} |",
        r.env_steps_per_s
    );
    let _ = writeln!(
        s,
        "| physics ticks/s | {:.2} M |",
        r.physics_ticks_per_s / 1e6
    );
    let _ = writeln!(
        s,
        "| training, paper settings: {} steps, {} updates | {:.1} s, {:.0} steps/s |",
        r.train_steps,
        r.train_updates,
        r.train_wall_s,
        r.train_steps as f64 / r.train_wall_s
    );
    if let Some((steps, wall_s)) = r.teach_training {
        let _ = writeln!(
            s,
            "| training `ar3n-teach` as shipped: {steps} steps | {wall_s:.1} s, {:.0} steps/s |",
            steps as f64 / wall_s
        );
    }
    let b = &r.personalisation;
    let _ = writeln!(
        s,
        "\n### The break's preparation (a personalised arm)\n\nPatient {}; T0–T1 of the paper's protocol, {} ticks, {} wind draws; fine-tune of {} steps.\n",
        b.patient, b.fitted_ticks, b.wind_draws, b.fine_tune_steps
    );
    let _ = writeln!(s, "| stage | s |");
    let _ = writeln!(s, "| --- | --- |");
    for (what, v) in [
        ("fit (and the draws)", b.fit_s),
        ("fine-tune", b.fine_tune_s),
        ("gate", b.gate_s),
        ("total", b.total_s),
        ("the break", b.break_s),
    ] {
        let _ = writeln!(s, "| {what} | {v:.1} |");
    }
    let _ = writeln!(s, "\nDecision: {}.", b.decision);
}
