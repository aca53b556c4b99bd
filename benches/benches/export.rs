//! The Parquet export of a 1-hour live recording's worth of samples: a study of 28 virtual
//! subjects (ER and the shipped policy, 14 each, the paper's protocol) kept at every tick,
//! 3.65 M ticks, exported with its measures (`ar3n study export --format parquet` does the
//! same). Issue 25's target: under 10 s on the 2-core VM, smaller than the SQLite file.
//!
//! `cargo bench -p ar3n-benches --bench export`; an element is one tick. The database is made
//! once (about a minute) and kept in `target/ar3n-bench-export/`; set `AR3N_BENCH_EXPORT_DB`
//! to export another study database (its first study).

use ar3n_study::admin;
use ar3n_study::offline::cohort::{self, CohortPlan};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use std::path::{Path, PathBuf};

const SUBJECTS_PER_ARM: u32 = 14;

fn made_database() -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let dir = root.join("target/ar3n-bench-export");
    let db = dir.join(format!("study-{SUBJECTS_PER_ARM}-per-arm.sqlite"));
    if db.exists() {
        return db;
    }
    std::fs::create_dir_all(&dir).unwrap();
    let partial = dir.join("making.sqlite");
    for f in ["", "-wal", "-shm"] {
        let _ = std::fs::remove_file(format!("{}{f}", partial.display()));
    }
    let t0 = std::time::Instant::now();
    admin::create_study(
        &partial,
        &admin::NewStudyRequest {
            name: "export-bench",
            protocol: "paper",
            arms: "er,policy",
            seed: Some(1),
            block_size: Some(2),
            created_unix_ms: 0,
        },
    )
    .unwrap();
    let mut store = ar3n_store::Store::open(&partial).unwrap();
    let study = admin::find_study(&store, None).unwrap();
    let cfg = ar3n_core::Config::default();
    let settings = ar3n_personal::Settings::default();
    let plan = CohortPlan {
        subjects: SUBJECTS_PER_ARM,
        sample_every: 1,
        threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
        config_toml: "",
        cfg: &cfg,
        policy: Ok(root.join("policies/ar3n-default.onnx")),
        teach: Ok(root.join("policies/ar3n-teach.onnx")),
        clock: || 0,
        personalisation: &settings,
        online: None,
    };
    let plans = cohort::sessions(&mut store, &study, &plan).unwrap();
    let policy = cohort::policy_for(&plans, &plan).unwrap();
    cohort::simulate_all(&mut store, &plan, &plans, &policy, |_, _| {}).unwrap();
    store.checkpoint().unwrap();
    drop(store);
    std::fs::rename(&partial, &db).unwrap();
    eprintln!(
        "export bench: made {} in {:.0} s",
        db.display(),
        t0.elapsed().as_secs_f64()
    );
    db
}

fn bytes_in(dir: &Path) -> u64 {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().metadata().unwrap().len())
        .sum()
}

fn export(c: &mut Criterion) {
    let db = std::env::var_os("AR3N_BENCH_EXPORT_DB").map_or_else(made_database, PathBuf::from);
    let store = ar3n_store::Store::open(&db).unwrap();
    let study = admin::find_study(&store, None).unwrap();
    let ticks: u64 = store
        .subjects(&study)
        .unwrap()
        .iter()
        .flat_map(|s| store.subject_trials(s.key).unwrap())
        .map(|t| store.samples(t.trial).unwrap().len() as u64)
        .sum();
    let out = std::env::temp_dir().join(format!("ar3n-bench-export-{}", std::process::id()));
    let mut g = c.benchmark_group("export");
    g.sample_size(10);
    g.throughput(Throughput::Elements(ticks));
    g.bench_function(format!("parquet_{ticks}_ticks_with_measures"), |b| {
        b.iter(|| {
            let _ = std::fs::remove_dir_all(&out);
            ar3n_export::study_parquet(&store, &study, false, &out).unwrap()
        })
    });
    g.finish();
    eprintln!(
        "export bench: {ticks} ticks; the SQLite file {:.0} MB, the Parquet files {:.0} MB",
        std::fs::metadata(&db).unwrap().len() as f64 / 1e6,
        bytes_in(&out) as f64 / 1e6
    );
    let _ = std::fs::remove_dir_all(&out);
}

criterion_group!(benches, export);
criterion_main!(benches);
