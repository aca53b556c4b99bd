//! What stops a soak before or outside its invariants: its arguments, the system not
//! starting, a file it cannot write; and the broken invariants themselves.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum SoakError {
    #[error("unknown fault `{given}`; the faults are {known}")]
    UnknownFault { given: String, known: String },
    #[error("--window must be at least 1 s")]
    Window,
    #[error(transparent)]
    Prepare(#[from] ar3n_system::PrepareError),
    #[error(transparent)]
    Instance(#[from] ar3n_msg::InstanceError),
    #[error(transparent)]
    NotStarted(#[from] ar3n_system::NotStarted),
    #[error("cannot install the signal handlers")]
    Signals(#[source] std::io::Error),
    #[error("cannot start the {0}")]
    Spawn(&'static str, #[source] std::io::Error),
    #[error("{what} {}", path.display())]
    Io {
        what: &'static str,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot write the report as JSON")]
    Json(#[from] serde_json::Error),
    #[error("the soak broke {count} invariant(s); see {}", summary.display())]
    Broke { count: usize, summary: PathBuf },
}

/// The soak's error for a file it could not read or write.
pub(crate) fn io(
    what: &'static str,
    path: &std::path::Path,
) -> impl FnOnce(std::io::Error) -> SoakError {
    let path = path.to_owned();
    move |source| SoakError::Io { what, path, source }
}

/// The monitor could not open its topics.
#[derive(Debug, thiserror::Error)]
pub enum MonitorError {
    #[error(transparent)]
    Node(#[from] ar3n_msg::NodeError),
    #[error(transparent)]
    Port(#[from] ar3n_msg::PortError),
}
