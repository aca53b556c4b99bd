//! Asking a running policy daemon to activate a policy file (`ar3n policy activate`, the
//! console's activation, the soak's swaps).

use ar3n_msg::{Instance, PolicyRequest, Text, monotonic_ns, services};
use std::path::Path;
use std::time::{Duration, Instant};

/// Asking for an activation failed: the daemon could not be reached, or it refused.
#[derive(Debug, thiserror::Error)]
pub enum ActivationError {
    #[error(transparent)]
    Node(#[from] ar3n_msg::NodeError),
    #[error("cannot reach the policy daemon's control service")]
    Reach(#[source] ar3n_msg::PortError),
    #[error("cannot send the request to the policy daemon: {0}")]
    Send(String),
    /// The daemon's own words: why it kept the policy it has.
    #[error("{0}")]
    Refused(String),
    #[error(
        "no answer from the policy daemon of instance `{instance}` within {timeout:?}: is it \
         running (`ar3n status`)?"
    )]
    NoAnswer { instance: String, timeout: Duration },
}

/// Asks the instance's policy daemon to validate and activate `file`; returns the new
/// policy's id and the daemon's answer, or its refusal as the error.
pub fn request_activation(
    file: &Path,
    instance: &Instance,
    timeout: Duration,
) -> Result<(u64, String), ActivationError> {
    let path = std::fs::canonicalize(file).unwrap_or_else(|_| file.to_path_buf());
    let node = ar3n_msg::node(instance, &format!("cli-{}", std::process::id()))?;
    let client = services::policy_control_client(&node).map_err(ActivationError::Reach)?;
    let pending = client
        .send_copy(PolicyRequest {
            seq: 1,
            t_ns: monotonic_ns(),
            path: Text::new(&path.display().to_string()),
        })
        .map_err(|e| ActivationError::Send(format!("{e:?}")))?;
    let start = Instant::now();
    loop {
        if let Ok(Some(r)) = pending.receive() {
            let r = r.payload();
            if r.ok == 1 {
                return Ok((r.policy_id, r.message.as_str().to_owned()));
            }
            return Err(ActivationError::Refused(r.message.as_str().to_owned()));
        }
        if start.elapsed() > timeout {
            return Err(ActivationError::NoAnswer {
                instance: instance.name().to_owned(),
                timeout,
            });
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}
