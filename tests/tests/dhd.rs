//! The Force Dimension driver without the hardware, through the same code path: the real
//! `ar3n-device-dhd` loads the fake SDK (`libar3n_fake_dhd.so`, tests/fake-dhd) through its
//! real loader and runs its own 1 kHz loop on it; each `dhdSetForce` is one tick of a handle
//! moved by the core's virtual patient. What the fake saw from inside the device (forces
//! enabled, the force after a fault, the device closed) is read from its log. The tests
//! every driver passes are in `ar3n_system_tests::fake_driver`.

use ar3n_msg::DeviceStatus;
use ar3n_system_tests::bin;
use ar3n_system_tests::device::{Commands, norm, states_until, wait_exit};
use ar3n_system_tests::fake_driver::FakeDriver;

const DHD: FakeDriver = FakeDriver {
    kind: "dhd",
    library_env: "AR3N_DHD_LIB",
    fake_library: "libar3n_fake_dhd.so",
    scenario_env: "AR3N_FAKE_DHD",
    log_env: "AR3N_FAKE_DHD_LOG",
    // The fake reads the driver's configuration (its device type, its buttons).
    config_env: Some("AR3N_FAKE_DHD_CONFIG"),
    force_on: "force enabled",
    closed: "device closed",
};

#[test]
fn a_session_on_the_fake_falcon_matches_the_offline_simulator() {
    let (stderr, log) = DHD.session_matches_the_offline_simulator();
    assert!(
        stderr.contains("Falcon (fake DHD) (falcon, serial 4242)")
            && stderr.contains("workspace about 10 cm across, 0.143 task cm per device mm"),
        "{stderr}"
    );
    for line in ["max force set to 3.30 N", "force disabled"] {
        assert!(
            log.contains(line),
            "the fake device saw no `{line}`:\n{log}"
        );
    }
    assert!(!log.contains("BEFORE THE MAX FORCE WAS SET"), "{log}");
    assert!(!log.contains("BEFORE THE DEVICE WAS READY"), "{log}");
}

/// A force-off cause or a failed SDK call mid-run: besides what every driver does, what
/// the driver says was done (a device that switched its forces off did so itself; one
/// that stopped answering may not have received the zero).
fn fault_zeroes_the_force(scenario: &str, name: &str, bit: DeviceStatus) {
    let said = if scenario == "comm-error" {
        "zero force and forces off were sent, which a device that no longer answers may not"
    } else {
        "force was set to zero and disabled"
    };
    let (daemon, _) = DHD.fault_zeroes_the_force(scenario, name, bit);
    assert!(daemon.contains(said), "{daemon}");
}

#[test]
fn the_force_button_zeroes_the_force_within_one_period() {
    fault_zeroes_the_force(
        "force-off=button",
        "DHD_FORCEOFF_BUTTON",
        DeviceStatus::FORCE_BUTTON,
    );
}

#[test]
fn the_velocity_threshold_zeroes_the_force_within_one_period() {
    fault_zeroes_the_force(
        "force-off=velocity",
        "DHD_FORCEOFF_VELOCITY",
        DeviceStatus::EXCEEDED_VELOCITY,
    );
}

#[test]
fn the_watchdog_zeroes_the_force_within_one_period() {
    fault_zeroes_the_force(
        "force-off=watchdog",
        "DHD_FORCEOFF_WATCHDOG",
        DeviceStatus::WATCHDOG,
    );
}

#[test]
fn software_force_off_zeroes_the_force_within_one_period() {
    fault_zeroes_the_force(
        "force-off=software",
        "DHD_FORCEOFF_SOFTWARE",
        DeviceStatus::SOFTWARE_OFF,
    );
}

#[test]
fn a_usb_disconnect_zeroes_the_force_within_one_period() {
    fault_zeroes_the_force(
        "force-off=usb",
        "DHD_FORCEOFF_USBDISCN",
        DeviceStatus::COMM_ERROR,
    );
}

#[test]
fn the_dead_man_sensor_zeroes_the_force_within_one_period() {
    fault_zeroes_the_force(
        "force-off=deadman",
        "DHD_FORCEOFF_DEADMAN",
        DeviceStatus::DEAD_MAN,
    );
}

#[test]
fn a_communication_error_zeroes_the_force_within_one_period() {
    fault_zeroes_the_force("comm-error", "a failed SDK call", DeviceStatus::COMM_ERROR);
}

#[test]
fn force_is_enabled_only_after_the_operator_presses_the_enable_button() {
    let mut sys = DHD.system("dhd-enable", "press=1@1.5");
    DHD.start(&mut sys, "[dhd]\nenable_buttons = 1\n");
    let states = states_until(&sys, 30.0, "states with force enabled", |v| {
        v.iter().any(|s| s.status().contains(DeviceStatus::ENABLED))
    });
    // Before the press, every state says forces are off.
    let first = states
        .iter()
        .position(|s| s.status().contains(DeviceStatus::ENABLED))
        .unwrap();
    assert!(first > 1000, "enabled after {first} states");
    sys.stop_all();
    let daemon = sys.log("device");
    assert!(daemon.contains("press button 0 on the device"), "{daemon}");
    let log = DHD.log(&sys);
    let frame: u64 = log
        .lines()
        .find_map(|l| l.strip_prefix("force enabled at frame "))
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("force was never enabled:\n{log}"));
    assert!(
        frame >= 1500,
        "force enabled at frame {frame}, before the press"
    );
    assert!(log.contains("(buttons 1)"), "{log}");
    assert!(!log.contains("BEFORE THE MAX FORCE WAS SET"), "{log}");
}

#[test]
fn a_button_held_at_start_enables_nothing() {
    // Held (or stuck) from the start: never seen released, so never a press.
    let mut sys = DHD.system("dhd-held", "buttons=1");
    DHD.start(
        &mut sys,
        "[dhd]\nenable_buttons = 1\nenable_timeout_s = 2\n",
    );
    wait_exit(&mut sys, 20.0);
    let daemon = sys.log("device");
    assert!(
        daemon.contains("forces were not enabled within 2 s"),
        "{daemon}"
    );
    let log = DHD.log(&sys);
    assert!(!log.contains("force enabled"), "{log}");
    assert!(log.contains("device closed"), "{log}");
}

#[test]
fn force_waits_for_the_device_to_be_ready_and_an_old_cause_or_a_missing_button_is_no_fault() {
    // No power for 1 s, a force-off cause left from an earlier session, and a device with
    // no buttons (every dhdGetButton refused).
    let mut sys = DHD.system(
        "dhd-ready",
        "not-ready@1.0,stale-cause=4,few-buttons=0,buttons=3",
    );
    DHD.start(&mut sys, "");
    let states = states_until(&sys, 30.0, "1 s of states with force enabled", |v| {
        v.iter()
            .filter(|s| s.status().contains(DeviceStatus::ENABLED))
            .count()
            > 1000
    });
    let first = states
        .iter()
        .position(|s| s.status().contains(DeviceStatus::ENABLED))
        .unwrap();
    assert!(first > 900, "enabled after {first} states");
    // Not ready: not calibrated in the states either.
    assert!(!states[0].status().contains(DeviceStatus::CALIBRATED));
    assert!(
        states
            .iter()
            .all(|s| !s.status().contains(DeviceStatus::FAULT))
    );
    assert!(states.iter().all(|s| s.buttons == 0));
    sys.stop_all();
    let log = DHD.log(&sys);
    assert!(!log.contains("BEFORE THE DEVICE WAS READY"), "{log}");
    let frame: u64 = log
        .lines()
        .find_map(|l| l.strip_prefix("force enabled at frame "))
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("force was never enabled:\n{log}"));
    assert!(frame >= 1000, "force enabled at frame {frame}");
}

#[test]
fn known_device_points_land_where_the_mapping_puts_them() {
    DHD.known_device_points_land_where_the_mapping_puts_them();
}

#[test]
fn the_mapping_follows_the_device_type_and_refuses_a_device_it_cannot_map() {
    // The default plane (y right, z up; depth x): on a Falcon a shape of 10 cm fills 70 %
    // of its 10 cm (0.143 cm per mm); on an omega.3 the motion is one to one.
    for (kind, scale) in [("falcon", 10.0 / 70.0), ("omega.3", 0.1)] {
        let mut sys = DHD.system(
            &format!("dhd-type-{kind}"),
            &format!("type={kind},hold=10:20:-30"),
        );
        DHD.start(&mut sys, "");
        let states = states_until(&sys, 30.0, "10 states", |v| v.len() > 10);
        let s = states.last().unwrap();
        let want = [20.0 * scale, -30.0 * scale, 10.0 * scale];
        let got = [s.position[0], s.position[1], s.depth_cm];
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 1e-9, "{kind}: {got:?} vs {want:?}");
        }
    }
    // A sigma.7: its workspace is not in the table, so the driver asks for the scale.
    let mut sys = DHD.system("dhd-type-sigma", "type=sigma.7");
    DHD.start(&mut sys, "");
    wait_exit(&mut sys, 20.0);
    let daemon = sys.log("device");
    assert!(daemon.contains("set dhd.scale_cm_per_mm"), "{daemon}");
    assert!(!DHD.log(&sys).contains("force enabled"));
    // A device of another type than the configuration names.
    let mut sys = DHD.system("dhd-wrong-type", "type=omega.3");
    DHD.start(&mut sys, "[dhd]\ndevice_type = \"falcon\"\n");
    wait_exit(&mut sys, 20.0);
    let daemon = sys.log("device");
    assert!(
        daemon.contains("not the falcon dhd.device_type asks for"),
        "{daemon}"
    );
    assert!(!DHD.log(&sys).contains("force enabled"));
}

#[test]
fn the_plane_spring_holds_the_pen_on_the_plane() {
    DHD.plane_spring_holds_the_pen_on_the_plane();
}

#[test]
fn the_dead_man_rule_withholds_force_until_a_button_is_held() {
    DHD.dead_man_rule_withholds_force_until_a_button_is_held();
}

#[test]
fn a_saturated_motor_is_reported_as_clamped() {
    let mut sys = DHD.system("dhd-saturate", "saturate=0.5");
    let _commands = Commands::start(&sys, [1.0, 0.0]);
    DHD.start(&mut sys, "");
    let states = states_until(&sys, 30.0, "clamped states", |v| {
        v.iter()
            .filter(|s| s.status().contains(DeviceStatus::CLAMPED) && norm(s.force) > 0.9)
            .count()
            > 50
    });
    assert!(!states.is_empty());
    sys.stop_all();
    let daemon = sys.log("device");
    let saturated: u64 = daemon
        .split("ticks with a motor saturated")
        .next()
        .and_then(|s| s.rsplit("; ").next())
        .and_then(|n| n.trim().parse().ok())
        .unwrap_or_else(|| panic!("no saturation count in:\n{daemon}"));
    assert!(saturated > 50, "{daemon}");
}

#[test]
fn a_loop_rate_the_sdk_reports_off_the_configured_one_stops_the_driver() {
    let mut sys = DHD.system("dhd-comfreq", "com-freq=500");
    let _commands = Commands::start(&sys, [1.0, 0.0]);
    DHD.start(&mut sys, "");
    // The loop latches it: zero force with the fault's bits from then on.
    let states = states_until(&sys, 30.0, "the rate's fault in the state", |v| {
        v.iter().rev().take(20).any(|s| {
            s.status()
                .contains(DeviceStatus::FAULT | DeviceStatus::DEVICE_ERROR)
        })
    });
    let faulted = states
        .iter()
        .position(|s| s.status().contains(DeviceStatus::FAULT))
        .unwrap();
    assert!(
        states[..faulted].iter().any(|s| norm(s.force) > 0.9),
        "force before it"
    );
    assert!(!states[faulted].status().contains(DeviceStatus::ENABLED));
    wait_exit(&mut sys, 30.0);
    let daemon = sys.log("device");
    assert!(
        daemon.contains("the SDK reports the device loop at 500 Hz against the configured 1000 Hz"),
        "{daemon}"
    );
    assert_eq!(sys.exit_code("device"), Some(3), "{daemon}");
    let log = DHD.log(&sys);
    assert!(
        log.contains("force disabled") && log.contains("device closed"),
        "{log}"
    );
}

#[test]
fn ar3n_up_does_not_restart_a_driver_stopped_by_a_force_off() {
    DHD.ar3n_up_does_not_restart_a_driver_stopped_by_a_fault("force-off=usb@3");
}

#[test]
fn device_check_on_the_fake_prints_the_device_and_live_positions_with_no_force() {
    let (ok, stdout, stderr, log) =
        DHD.check_on_the_fake("dhd-check", "type=omega.3,hold=7:15:-30");
    assert!(ok, "{stderr}\n{stdout}");
    for s in [
        "omega.3 (fake DHD) (type 33: omega.3)",
        "serial       4242",
        "workspace    about 16 cm across",
        "0.100 task cm per device mm",
        "x    1.50 cm  y   -3.00 cm  depth   0.70 cm",
        "(device     7.0    15.0   -30.0 mm)",
        "readings with no force; device closed",
    ] {
        assert!(stdout.contains(s), "no `{s}` in:\n{stdout}");
    }
    assert!(!log.contains("force enabled"), "{log}");
    assert!(!log.contains("max force set"), "{log}");
    assert!(log.contains("device closed"), "{log}");
}

#[test]
fn without_a_usable_library_device_check_says_what_to_install() {
    let hint = "install Force Dimension's SDK for Linux";
    let not_found = "no Force Dimension SDK library (libdhd) found";
    if ar3n_device_dhd::dhd::Dhd::load(None).is_err() {
        DHD.nothing_installed_names_what_was_searched(not_found, "libdhd.so.3", hint);
    }
    // The fake OpenHaptics library: a vendor library, but not this vendor's.
    let hd = bin("libar3n_fake_hd.so").display().to_string();
    DHD.unusable_libraries_are_named_with_what_to_install(hint, not_found, "dhdOpen", &[hd]);
    // The library loads but there is no device.
    let (ok, _, stderr, _) = DHD.check_on_the_fake("dhd-nodevice", "open-fails");
    assert!(!ok);
    assert!(
        stderr.contains("cannot open the Force Dimension device (the first one found)")
            && stderr.contains("no device found (fake)")
            && stderr.contains("udev rule"),
        "{stderr}"
    );
}
