//! The system of one instance as processes: what `ar3n up`, `ar3n soak`, `ar3n bench`,
//! `ar3n study run` and the system tests start.
//!
//! - [`launch`]: a [`Plan`] checked whole before anything starts, then [`prepare`]d (the
//!   instance locked, its run directory cleared, every daemon's command line) and started
//!   in order under a [`Supervisor`];
//! - [`supervise`]: readiness and watchdog over each daemon's `$NOTIFY_SOCKET`, restarts
//!   with back-off and a limit per window, as systemd would;
//! - [`process`]: how a process is stopped (a stopped one is continued first);
//! - [`bench`]: the system beside cyclictest with hot-swaps, timed from the daemons' own
//!   statistics (`ar3n bench`'s first part).
//!
//! No daemon crate is a dependency: the daemons are binaries found in a directory, and
//! this crate knows their command lines, not their code.

pub mod bench;
pub mod launch;
pub mod lock;
pub mod measure;
pub mod process;
pub mod supervise;
pub mod watch;

pub use launch::{
    ANY_PORT, DEFAULT_POLICY, DEFAULT_TEACH_POLICY, NotStarted, Plan, PrepareError, Prepared,
    SystemOptions, given_or_shipped, policy_or_shipped, prepare, read_stats, shipped_policy,
    start_all, start_system, stats_file, stop_on_signals, supervise_until_done,
};
pub use lock::{InstanceLock, LockError, lock_instance};
pub use supervise::{
    Event, EventKind, Poll, RestartPolicy, RestartSchedule, Spec, StartError, Supervisor, bin_dir,
    describe_exit,
};
