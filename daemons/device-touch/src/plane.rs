//! The Touch's mapping onto the writing plane and its virtual plane, from `[touch]`; the
//! mapping, spring and limits themselves are the device boundary's (`ar3n_device::plane`).

pub use ar3n_device::plane::*;

use ar3n_config::TouchParams;

/// `[touch]`'s mapping (device millimetres).
pub fn map(t: &TouchParams) -> PlaneMap {
    PlaneMap::new(
        t.plane_axes,
        t.scale_cm_per_mm,
        t.origin_mm,
        t.mirror_x,
        t.mirror_depth,
    )
}

/// `[touch]`'s virtual plane at the tick `dt_s`.
pub fn spring(t: &TouchParams, dt_s: f64) -> PlaneSpring {
    PlaneSpring::new(
        t.plane_stiffness_n_per_cm,
        t.plane_damping_n_s_per_cm,
        t.plane_max_force_n,
        dt_s,
    )
}
