//! The study database's write path: one transaction of 100 ms of 1 kHz servo cycles (the
//! recorder's batch) and of one second, into a WAL file; and the file's size per hour of
//! recording (printed once).

use ar3n_store::{Batch, RunInfo, Sample, Store, TrialInfo, TrialRecorder};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};

fn sample(tick: u64) -> Sample {
    let t = tick as f64 * 1e-3;
    Sample {
        t_ns: tick * 1_000_000,
        position: [t.sin(), t.cos()],
        desired: [t.sin() + 0.01, t.cos()],
        error_cm: 0.01 + (t * 3.0).sin().abs(),
        progress_cm: t,
        kappa: 0.3,
        force: [0.1 * t.cos(), -0.2],
        flags: 0,
        fault: 0,
        applied: [0.1, -0.2],
    }
}

fn open(tag: &str) -> (Store, TrialRecorder, std::path::PathBuf) {
    let dir = std::env::temp_dir().join(format!("ar3n-bench-store-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("study.sqlite");
    let mut s = Store::open(&path).unwrap();
    let run = s
        .begin_run(&RunInfo {
            started_unix_ms: 0,
            software_version: "bench".into(),
            instance: "bench".into(),
            config_toml: String::new(),
            uid: None,
            subject: None,
        })
        .unwrap();
    let (t, _) = s
        .trial(
            run,
            &TrialInfo {
                session: 1,
                trial_id: 1,
                name: "bench".into(),
                shape: "circle".into(),
                assistance: "policy".into(),
                patient_seed: 1,
                blinded: false,
            },
        )
        .unwrap();
    (s, TrialRecorder::new(t, None), dir)
}

fn size_per_hour() {
    let (mut s, mut rec, dir) = open("size");
    let mut b = Batch::default();
    let ticks = 600_000; // 10 minutes at 1 kHz
    for tick in 0..ticks {
        rec.sample(&mut b, tick, sample(tick));
        if b.len() == 100 {
            s.write(&mut b).unwrap();
        }
    }
    s.write(&mut b).unwrap();
    s.checkpoint().unwrap();
    let bytes: u64 = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().metadata().unwrap().len())
        .sum();
    eprintln!(
        "store: {} samples in {:.1} MB: {:.0} bytes per sample, {:.0} MB per hour of 1 kHz recording",
        ticks,
        bytes as f64 / 1e6,
        bytes as f64 / ticks as f64,
        bytes as f64 / ticks as f64 * 3.6e6 / 1e6
    );
    let _ = std::fs::remove_dir_all(dir);
}

fn writes(c: &mut Criterion) {
    size_per_hour();
    let mut g = c.benchmark_group("store");
    for batch in [100u64, 1000] {
        let (mut s, mut rec, dir) = open(&format!("w{batch}"));
        let mut tick = 0;
        g.throughput(Throughput::Elements(batch));
        g.bench_function(
            format!("write {batch} samples in one transaction"),
            |bench| {
                bench.iter(|| {
                    let mut b = Batch::default();
                    for _ in 0..batch {
                        rec.sample(&mut b, tick, sample(tick));
                        tick += 1;
                    }
                    s.write(&mut b).unwrap();
                })
            },
        );
        let _ = std::fs::remove_dir_all(dir);
    }
    g.finish();
}

criterion_group!(benches, writes);
criterion_main!(benches);
