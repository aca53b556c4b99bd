//! Session files: parse and validate a session with the default model configuration.
//! Relative CSV shapes resolve against a scratch directory holding two small shapes, so the
//! fuzzer can reach the CSV path without touching anything else on the machine.
#![no_main]

use ar3n_config::SystemConfig;
use ar3n_core::Config;
use ar3n_session::Session;
use libfuzzer_sys::fuzz_target;
use std::path::PathBuf;
use std::sync::OnceLock;

fn setup() -> &'static (Config, PathBuf) {
    static S: OnceLock<(Config, PathBuf)> = OnceLock::new();
    S.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("ar3n-fuzz-session-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("a.csv"), "x,y\n0,0\n5,0\n5,5\n0,5\n").unwrap();
        std::fs::write(dir.join("b.csv"), "0,0\n1,1\n2,0\n3,1\n").unwrap();
        (SystemConfig::default().model(), dir)
    })
}

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let (cfg, dir) = setup();
    if let Ok(s) = Session::parse(text, "fuzz.toml", Some(dir), cfg) {
        assert!(!s.runs.is_empty(), "a parsed session has no runs");
        for (i, r) in s.runs.iter().enumerate() {
            assert_eq!(r.index, i);
            assert!(r.time_limit_s.is_finite() && r.time_limit_s > 0.0);
            assert!(r.shape.path.points().len() >= 2);
            let _ = r.assistance.label();
        }
    }
});
