//! Policy files: load (decode, check, optimise, validate) arbitrary bytes; a policy that
//! loads must give a finite gain in [0, 1] or a clean error on any history (`gain`'s
//! contract: a non-finite or out-of-range result is an error, never returned).
#![no_main]

use ar3n_policy::{INPUT_LEN, Limits, Policy};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let limits = Limits::default();
    let mut p = match Policy::load_bytes(data, "fuzz", &limits) {
        Ok(p) => p,
        Err(e) => {
            // `AR3N_FUZZ_VERBOSE=1 …/policy FILE` shows why a file was refused.
            if std::env::var_os("AR3N_FUZZ_VERBOSE").is_some() {
                eprintln!("refused: {e}");
            }
            return;
        }
    };
    if std::env::var_os("AR3N_FUZZ_VERBOSE").is_some() {
        eprintln!("loaded: {p:?}");
    }
    let mut histories: Vec<[f32; INPUT_LEN]> = vec![
        [0.0; INPUT_LEN],
        [1.0; INPUT_LEN],
        [-1.0; INPUT_LEN],
        [1e30; INPUT_LEN],
        [f32::MAX; INPUT_LEN],
        [f32::NAN; INPUT_LEN],
        [f32::INFINITY; INPUT_LEN],
    ];
    // One history from the input's own bytes.
    let mut own = [0.0f32; INPUT_LEN];
    for (i, c) in data.chunks(4).take(INPUT_LEN).enumerate() {
        let mut b = [0u8; 4];
        b[..c.len()].copy_from_slice(c);
        own[i] = f32::from_le_bytes(b);
    }
    histories.push(own);
    for h in &histories {
        if let Ok(k) = p.gain(h) {
            assert!(
                k.is_finite() && (0.0..=1.0).contains(&k),
                "gain {k} on {h:?}"
            );
        }
    }
});
