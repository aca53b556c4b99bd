//! `[web]`: the patient display and the operator console (`ar3n-web`).

use crate::ConfigError;
use serde::{Deserialize, Serialize};
use std::net::SocketAddr;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WebParams {
    /// Address and port to serve on; port 0 picks a free one (written to
    /// `<run dir>/web.addr`). A non-loopback address needs `token`.
    pub listen: String,
    /// Operators' access token: required on every request when set (a login form sets it
    /// as a cookie), and required to be set for a non-loopback `listen`. At least 16
    /// characters.
    pub token: String,
    /// Where the console lists policy files (`*.onnx`) to activate.
    pub policies_dir: String,
    /// How the console's sessions personalise: a settings file as `ar3n study run
    /// --personalisation` reads (a `personalised` arm's break, a personalised course's refit
    /// before each session); empty: the built-in settings, sized for a release build.
    pub personalisation: String,
}

impl Default for WebParams {
    fn default() -> Self {
        WebParams {
            listen: "127.0.0.1:8350".into(),
            token: String::new(),
            policies_dir: "policies".into(),
            personalisation: String::new(),
        }
    }
}

/// Shortest token accepted (a guessable one is no protection).
pub const MIN_TOKEN_LEN: usize = 16;

impl WebParams {
    pub fn listen_addr(&self, origin: &str) -> Result<SocketAddr, ConfigError> {
        self.listen.parse().map_err(|e| ConfigError::Invalid {
            origin: origin.to_owned(),
            key: "web.listen".into(),
            value: self.listen.clone(),
            reason: format!("{e}: write an address and a port, e.g. 127.0.0.1:8350"),
        })
    }

    pub fn validate(&self, origin: &str) -> Result<(), ConfigError> {
        let addr = self.listen_addr(origin)?;
        if !self.token.is_empty() && self.token.chars().count() < MIN_TOKEN_LEN {
            return Err(ConfigError::Invalid {
                origin: origin.to_owned(),
                key: "web.token".into(),
                value: "(not shown)".into(),
                reason: format!("must be at least {MIN_TOKEN_LEN} characters"),
            });
        }
        if !addr.ip().is_loopback() && self.token.is_empty() {
            return Err(ConfigError::Invalid {
                origin: origin.to_owned(),
                key: "web.listen".into(),
                value: self.listen.clone(),
                reason: format!(
                    "is reachable from other machines: set web.token (at least \
                     {MIN_TOKEN_LEN} characters) so that only operators can drive the \
                     console, or listen on 127.0.0.1"
                ),
            });
        }
        Ok(())
    }
}
