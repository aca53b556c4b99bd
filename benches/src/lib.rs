//! Benchmarks live in `benches/`; run them with `cargo bench -p ar3n-benches`.
