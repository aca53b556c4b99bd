//! The system configuration file: parse, validate, take the model's part, and round-trip
//! through TOML. A configuration that validates must also be usable: build a built-in
//! shape with it and run an environment for a few decisions.
#![no_main]

use ar3n_config::SystemConfig;
use ar3n_core::{AssistLaw, Env, Shape};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(cfg) = SystemConfig::from_toml_str(text, "fuzz") else {
        return;
    };
    cfg.validate("fuzz")
        .expect("from_toml_str returned a configuration that does not validate");
    let model = cfg.model();
    model
        .validate("fuzz")
        .expect("the model's part of a valid system configuration does not validate");
    let toml = cfg.to_toml();
    let back = SystemConfig::from_toml_str(&toml, "round trip")
        .unwrap_or_else(|e| panic!("the written configuration does not parse: {e}\n{toml}"));
    // Floats are written in shortest round-trip form, so the values come back identical
    // (NaN never validates, so `==` is meaningful).
    assert_eq!(back, cfg, "round trip changed the configuration:\n{toml}");

    // A valid configuration must be usable by the model.
    if let Ok(shape) = Shape::builtin("square", &model) {
        let mut env = Env::new(
            &model,
            AssistLaw::Proportional {
                rho_n_per_cm: model.assist.rho_n_per_cm,
            },
            &shape,
            1,
        );
        for k in [0.0, 0.5, 1.0] {
            if env.step(k).done() {
                break;
            }
        }
        let _ = env.metrics();
    }
});
