//! `ar3n-policy`: policy inference with hot-swap.

fn main() -> std::process::ExitCode {
    ar3n_daemon::main(ar3n_policy_daemon::run)
}
