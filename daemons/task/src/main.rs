//! `ar3n-task`: the task (game state) daemon.

fn main() -> std::process::ExitCode {
    ar3n_daemon::main(ar3n_task::run)
}
