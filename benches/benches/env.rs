//! Environment throughput: physics steps (1 kHz ticks) per second on one core.
//!
//! `cargo bench -p ar3n-benches --bench env`; criterion reports elements/s, where an
//! element is one physics tick (an environment step is 20 of them).

use ar3n_core::{AssistLaw, Config, Env, Shape, Vec2};
use criterion::{BatchSize, Criterion, Throughput, criterion_group, criterion_main};
use std::hint::black_box;

const STEPS: u64 = 1000;

fn env_steps(c: &mut Criterion) {
    let cfg = Config::default();
    let shapes = Shape::all(&cfg).unwrap();
    let ticks = STEPS * cfg.env.substeps() as u64;
    let mut g = c.benchmark_group("env");
    g.throughput(Throughput::Elements(ticks));
    for (name, law, kappa) in [
        ("none", AssistLaw::None, 0.0),
        ("er", AssistLaw::error_reduction(&cfg.assist), 0.0),
        ("proportional", AssistLaw::proportional(&cfg.assist), 0.5),
    ] {
        g.bench_function(format!("{name}_1000_steps"), |b| {
            let mut env = Env::new(&cfg, law, &shapes[0], 1);
            let mut episode = 0u64;
            b.iter(|| {
                for _ in 0..STEPS {
                    if env.step(black_box(kappa)).done() {
                        episode += 1;
                        let s = &shapes[episode as usize % shapes.len()];
                        env.reset(s, episode);
                    }
                }
                black_box(env.observation()[0])
            });
        });
    }
    g.finish();
}

fn projection(c: &mut Criterion) {
    let cfg = Config::default();
    let shape = Shape::builtin("lissajous", &cfg).unwrap();
    let mut g = c.benchmark_group("projection");
    g.throughput(Throughput::Elements(1));
    g.bench_function("tracker_update", |b| {
        b.iter_batched(
            || ar3n_core::Tracker::new(&cfg.tracking),
            |mut tr| {
                let x = shape.path.point_at(10.0) + Vec2::new(0.3, 0.2);
                tr.update(&shape.path, black_box(x))
            },
            BatchSize::SmallInput,
        )
    });
    g.finish();
}

criterion_group!(benches, env_steps, projection);
criterion_main!(benches);
