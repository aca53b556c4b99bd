//! `ar3n-servo`: the 1 kHz assistance servo.

fn main() -> std::process::ExitCode {
    ar3n_daemon::main(ar3n_servo::run)
}
