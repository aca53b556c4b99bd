//! The AR3n model, shared by the daemons, the trainer and the offline simulator.
//!
//! Pure Rust, no IPC and no inference runtime: paths and projection, the built-in
//! and user shapes, the virtual patient of the paper's eq. 1, force-to-motion
//! dynamics, the assistance laws, the reward of eq. 5, the 50 Hz environment that
//! steps 1 kHz physics, and per-episode metrics.
//!
//! Units: positions in centimetres, forces in newtons, time in seconds.

pub mod assist;
pub mod config;
pub mod dynamics;
pub mod env;
pub mod geometry;
pub mod learning;
pub mod metrics;
pub mod online;
pub mod patient;
pub mod reward;
pub mod rng;
pub mod shapes;
pub mod timing;
pub mod window;

pub use ar3n_types::{Assistance, HISTORY_LEN, MAX_PATH_SAMPLES};

/// A point or vector in the device's horizontal workspace plane, in centimetres.
pub type Vec2 = nalgebra::Vector2<f64>;

pub use assist::Assistant;
pub use assist::{AssistCommand, AssistLaw, AssistParams, EmkenParams};
pub use config::{Config, ConfigError};
pub use env::{Env, EnvParams, StepOutcome, TracePoint};
pub use geometry::{Path, PathError, Projection, Tracker, TrackingParams};
pub use learning::{ErrorResponse, Learner, LearnerState, LearningParams, SlackingParams};
pub use metrics::EpisodeMetrics;
pub use patient::{PatientParams, Plant, VirtualPatient};
pub use reward::{ErrorTerm, KappaRate, RewardParams, RewardTerms};
pub use shapes::{Shape, ShapeError, Split};
pub use window::{Decision, DecisionWindow};
