//! Shape CSV files: parse into a shape, then use it as the servo and the environment
//! do (arc-length queries, projections, the tracker, a few environment decisions), since
//! a shape that parses but then crashes the model is a bug of the loader.
#![no_main]

use ar3n_core::{AssistLaw, Config, Env, Shape, Tracker, Vec2};
use libfuzzer_sys::fuzz_target;
use std::sync::OnceLock;

fn cfg() -> &'static Config {
    static C: OnceLock<Config> = OnceLock::new();
    C.get_or_init(Config::default)
}

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let cfg = cfg();
    let Ok(shape) = Shape::from_csv_str("fuzz", text, cfg) else {
        return;
    };
    let p = &shape.path;
    let len = p.length();
    assert!(len.is_finite() && len >= ar3n_core::geometry::MIN_PATH_LENGTH_CM);
    assert!(p.points().len() >= 2);
    assert!(p.spacing() > 0.0 && p.spacing().is_finite());
    let (start, end) = (p.start(), p.end());
    for s in [-1.0, 0.0, 0.25 * len, 0.5 * len, len, 2.0 * len, f64::NAN] {
        let x = p.point_at(s);
        let t = p.tangent_at(s);
        if !s.is_nan() {
            assert!(x.x.is_finite() && x.y.is_finite(), "point_at({s}) = {x:?}");
            assert!((t.norm() - 1.0).abs() < 1e-6, "tangent_at({s}) = {t:?}");
        }
    }
    let probes = [
        start,
        end,
        (start + end) / 2.0,
        start + Vec2::new(0.3, -0.2),
        Vec2::new(1e3, -1e3),
    ];
    for x in probes {
        let pr = p.project(x);
        assert!(pr.error.is_finite() && pr.error >= 0.0, "{pr:?}");
        assert!(pr.s >= 0.0 && pr.s <= len, "{pr:?}");
        assert!((pr.tangent.norm() - 1.0).abs() < 1e-6, "{pr:?}");
    }
    // Follow the path a little off it, as a patient would.
    let mut tr = Tracker::new(&cfg.tracking);
    let mut last = 0.0;
    let n = 64;
    for i in 0..=n {
        let s = len * i as f64 / n as f64;
        let t = p.tangent_at(s);
        let x = p.point_at(s) + Vec2::new(-t.y, t.x) * 0.2;
        let pr = tr.update(p, x);
        assert!(pr.error.is_finite());
        assert!(tr.progress() >= last);
        last = tr.progress();
    }
    let mut env = Env::new(
        cfg,
        AssistLaw::ErrorReduction {
            zone_cm: 0.3,
            gain_n_per_cm: 3.0,
        },
        &shape,
        7,
    );
    for _ in 0..3 {
        let o = env.step(0.5);
        assert!(o.reward.is_finite(), "{o:?}");
        if o.done() {
            break;
        }
    }
});
