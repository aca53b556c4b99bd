//! `ar3n-device-sim`: stands in for the Geomagic Touch and its driver.

fn main() -> std::process::ExitCode {
    ar3n_daemon::main(ar3n_device_sim::run)
}
