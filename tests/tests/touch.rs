//! The Geomagic Touch driver without the hardware, through the same code path: the real
//! `ar3n-device-touch` loads the fake HDAPI library (`libar3n_fake_hd.so`, tests/fake-hd)
//! through its real loader, and the fake's scheduler thread calls the driver's callback at
//! 1 kHz with a stylus moved by the core's virtual patient. What the fake saw from inside
//! the device (the force after a fault, force output off, the scheduler stopped) is read
//! from its log. The tests every driver passes are in `ar3n_system_tests::fake_driver`.

use ar3n_msg::DeviceStatus;
use ar3n_system_tests::bin;
use ar3n_system_tests::device::states_until;
use ar3n_system_tests::fake_driver::FakeDriver;
use std::process::Command;

const TOUCH: FakeDriver = FakeDriver {
    kind: "touch",
    library_env: "AR3N_HD_LIB",
    fake_library: "libar3n_fake_hd.so",
    scenario_env: "AR3N_FAKE_HD",
    log_env: "AR3N_FAKE_HD_LOG",
    config_env: None,
    force_on: "force output enabled",
    closed: "device disabled",
};

#[test]
fn a_session_on_the_fake_touch_matches_the_offline_simulator() {
    let (stderr, log) = TOUCH.session_matches_the_offline_simulator();
    assert!(stderr.contains("Touch (fake HDAPI)"), "{stderr}");
    for line in ["force output disabled", "scheduler stopped"] {
        assert!(
            log.contains(line),
            "the fake device saw no `{line}`:\n{log}"
        );
    }
    assert!(!log.contains("NOT CALIBRATED"), "{log}");
}

/// A scheduler error mid-run: besides what every driver does, the error's code in the
/// fake's log, force output off and the scheduler stopped at exit.
fn fault_zeroes_the_force(kind: &str, code: &str, bit: DeviceStatus) {
    let (daemon, log) = TOUCH.fault_zeroes_the_force(kind, code, bit);
    assert!(log.contains(&format!("fault {code} at frame")), "{log}");
    for line in ["force output disabled", "scheduler stopped"] {
        assert!(log.contains(line), "{kind}: no `{line}`:\n{log}");
    }
    assert!(
        daemon.contains("force was set to zero and disabled"),
        "{daemon}"
    );
}

#[test]
fn a_communication_error_mid_trial_zeroes_the_force_within_one_period() {
    fault_zeroes_the_force("comm-error", "HD_COMM_ERROR", DeviceStatus::COMM_ERROR);
}

#[test]
fn exceeded_velocity_zeroes_the_force_within_one_period() {
    fault_zeroes_the_force(
        "velocity",
        "HD_EXCEEDED_MAX_VELOCITY",
        DeviceStatus::EXCEEDED_VELOCITY,
    );
}

#[test]
fn warm_motors_zero_the_force_within_one_period() {
    fault_zeroes_the_force("warm-motors", "HD_WARM_MOTORS", DeviceStatus::WARM_MOTORS);
}

#[test]
fn exceeded_force_zeroes_the_force_within_one_period() {
    fault_zeroes_the_force(
        "exceeded-force",
        "HD_EXCEEDED_MAX_FORCE",
        DeviceStatus::EXCEEDED_FORCE,
    );
}

#[test]
fn force_is_enabled_only_after_the_stylus_was_in_the_inkwell() {
    let mut sys = TOUCH.system("touch-inkwell", "inkwell=1.5");
    TOUCH.start(&mut sys, "");
    let states = states_until(&sys, 30.0, "50 states after calibration", |v| v.len() > 50);
    assert!(
        states
            .iter()
            .all(|s| s.status().contains(DeviceStatus::CALIBRATED))
    );
    sys.stop_all();
    let daemon = sys.log("device");
    assert!(daemon.contains("put the stylus in the inkwell"), "{daemon}");
    let log = TOUCH.log(&sys);
    let frame: u64 = log
        .lines()
        .find_map(|l| l.strip_prefix("force output enabled at frame "))
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("force was never enabled:\n{log}"));
    assert!(
        frame >= 1500,
        "force enabled at frame {frame}, before the inkwell"
    );
    assert!(!log.contains("NOT CALIBRATED"), "{log}");
}

#[test]
fn known_device_points_land_where_the_mapping_puts_them() {
    let sys = TOUCH.known_device_points_land_where_the_mapping_puts_them();
    // What the operator sees.
    let out = Command::new(bin("ar3n"))
        .args(["status", "--instance", sys.instance.name()])
        .output()
        .unwrap();
    let status = String::from_utf8_lossy(&out.stdout);
    assert!(
        status.contains(
            "device: force enabled, calibrated, no fresh command; depth -1.00 cm, buttons 11"
        ),
        "{status}"
    );
}

#[test]
fn the_plane_spring_holds_the_pen_on_the_plane() {
    TOUCH.plane_spring_holds_the_pen_on_the_plane();
}

#[test]
fn the_dead_man_rule_withholds_force_until_a_button_is_held() {
    TOUCH.dead_man_rule_withholds_force_until_a_button_is_held();
}

#[test]
fn ar3n_up_does_not_restart_a_driver_stopped_by_a_hardware_fault() {
    TOUCH.ar3n_up_does_not_restart_a_driver_stopped_by_a_fault("comm-error@3");
}

#[test]
fn device_check_on_the_fake_prints_the_device_and_live_positions_with_no_force() {
    let (ok, stdout, stderr, log) = TOUCH.check_on_the_fake("touch-check", "hold=15:-30:7");
    assert!(ok, "{stderr}\n{stdout}");
    for s in [
        "Touch (fake HDAPI)",
        "FAKE-0001",
        "3.30 N (nominal)",
        "0.88 N (nominal)",
        "using inkwell",
        "x    1.50 cm  y   -3.00 cm  depth   0.70 cm",
        "calibration: calibrated",
        "with no force; scheduler stopped, device closed",
    ] {
        assert!(stdout.contains(s), "no `{s}` in:\n{stdout}");
    }
    assert!(!log.contains("force output enabled"), "{log}");
    assert!(
        log.contains("scheduler stopped") && log.contains("device disabled"),
        "{log}"
    );
}

#[test]
fn without_a_usable_library_device_check_says_what_to_install() {
    let hint = "install OpenHaptics for Linux";
    let not_found = "no OpenHaptics HDAPI library found";
    if ar3n_device_touch::hd::Hd::load(None).is_err() {
        TOUCH.nothing_installed_names_what_was_searched(not_found, "libHD.so.3.4", hint);
    }
    TOUCH.unusable_libraries_are_named_with_what_to_install(hint, not_found, "hdInitDevice", &[]);
    // The library loads but there is no device.
    let (ok, _, stderr, _) = TOUCH.check_on_the_fake("touch-nodevice", "init-fails");
    assert!(!ok);
    assert!(
        stderr.contains("cannot open the haptic device `default`")
            && stderr.contains("HD_COMM_ERROR")
            && stderr.contains("dialout"),
        "{stderr}"
    );
}
