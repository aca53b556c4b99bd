//! `ar3n-device-touch`: drives a Geomagic Touch through OpenHaptics' HDAPI.

fn main() -> std::process::ExitCode {
    ar3n_daemon::main(ar3n_device_touch::run)
}
