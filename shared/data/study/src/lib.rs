//! Studies, port-free: the protocol a subject follows (phases of shapes with an assistance,
//! breaks and instructions), the paper's protocol built in, the randomised allocation of
//! subjects to arms in balanced blocks, and a subject's protocol written as the session the
//! task runs. The database side is `ar3n-store`'s; the commands are `ar3n study`.

pub mod admin;
mod allocation;
mod code;
pub mod course;
#[cfg(feature = "offline")]
pub mod offline;
#[cfg(feature = "offline")]
pub mod personal;
pub mod profile;
mod protocol;
#[cfg(feature = "offline")]
pub mod refit;
mod subject;

pub use allocation::{Allocation, AllocationError, arm_labels};
pub use ar3n_session::{Arm, PolicyKind};
pub use code::{BadSubjectCode, NotVirtual, VirtualSubject, check_subject_code};
pub use protocol::{
    PAPER, PAPER_SHORT, PhaseAssistance, Protocol, ProtocolError, ProtocolPhase, builtin,
};
pub use subject::{SubjectSession, SubjectSessionError};
