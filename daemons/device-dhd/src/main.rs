//! `ar3n-device-dhd`: drives a Force Dimension device or a Novint Falcon through Force
//! Dimension's SDK.

fn main() -> std::process::ExitCode {
    ar3n_daemon::main(ar3n_device_dhd::run)
}
