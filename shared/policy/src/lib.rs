//! Policy files: ONNX networks mapping the last 25 tracking errors (newest first, cm) to
//! the assistance gain κ ∈ [0, 1].
//!
//! A file is loaded, optimised once and validated before it may run: its input and output
//! shapes, finite outputs inside [0, 1] on a fixed set of probe histories, an inference
//! time within budget, and a size limit. Output conventions: κ directly, or a squashed
//! action a ∈ [−1, 1] (what a Stable-Baselines3 export gives), declared in the file's
//! metadata under `ar3n.output` and mapped to κ = (a + 1) / 2. A policy's id is the hash
//! of its bytes.

pub mod writer;

use sha2::{Digest, Sha256};
use std::path::Path;
use tract_onnx::prelude::*;

/// Input length: the paper's n.
pub const INPUT_LEN: usize = 25;
/// Metadata key declaring the output convention.
pub const META_OUTPUT: &str = "ar3n.output";

/// How the file's output maps to κ.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutputConvention {
    /// The output is κ ∈ [0, 1].
    Kappa,
    /// The output is a ∈ [−1, 1]; κ = (a + 1) / 2.
    SquashedAction,
}

impl OutputConvention {
    pub fn as_str(&self) -> &'static str {
        match self {
            OutputConvention::Kappa => "kappa",
            OutputConvention::SquashedAction => "squashed-action",
        }
    }
}

/// What a policy must satisfy to run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Largest file accepted, bytes.
    pub max_file_bytes: u64,
    /// Largest p99 inference time over the probes, µs.
    pub max_inference_us: f64,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_file_bytes: 16 << 20,
            max_inference_us: 2000.0,
        }
    }
}

/// Parses an ONNX file into its protobuf model (for tools and tests that edit files).
pub fn decode(bytes: &[u8]) -> Result<tract_onnx::pb::ModelProto, String> {
    tract_onnx::onnx()
        .proto_model_for_read(&mut &bytes[..])
        .map_err(|e| format!("{e:#}"))
}

/// Encodes a protobuf model as an ONNX file.
pub fn encode(model: &tract_onnx::pb::ModelProto) -> Vec<u8> {
    prost::Message::encode_to_vec(model)
}

/// A policy's identity: the first 8 bytes of the SHA-256 of its file.
/// CPU time this thread has used, ns.
fn thread_cpu_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: a valid timespec to fill; the clock exists on every Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

pub fn policy_id(bytes: &[u8]) -> u64 {
    let h = Sha256::digest(bytes);
    u64::from_be_bytes(h[..8].try_into().expect("a SHA-256 has 32 bytes"))
}

/// Writes a policy (or anything beside it) so that the loader accepts it and a watching
/// daemon never sees half a file: a temporary file with mode 0644 whatever the umask, then
/// a rename over `path`.
pub fn write_file(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
    let name = path.file_name().ok_or_else(|| {
        std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            "the path has no file name",
        )
    })?;
    let tmp = path.with_file_name(format!(".{}.tmp", name.to_string_lossy()));
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(0o644)
        .open(&tmp)?;
    // `mode` is filtered by the umask; set it exactly.
    f.set_permissions(std::fs::Permissions::from_mode(0o644))?;
    f.write_all(bytes)?;
    f.sync_all()?;
    drop(f);
    std::fs::rename(&tmp, path)
}

/// The SHA-256 of a file, in hex (model cards, logs).
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Why a policy file was refused. Every message names the file and the check.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    #[error("{file}: cannot read it: {reason}")]
    Io { file: String, reason: String },
    #[error("{file}: not a regular file ({what})")]
    NotAFile { file: String, what: String },
    #[error(
        "{file}: refused: it is writable by {who} (mode {mode:04o}), so someone else could have replaced the policy; run `chmod go-w {file}`"
    )]
    Writable {
        file: String,
        who: &'static str,
        mode: u32,
    },
    #[error(
        "{file}: refused: it is owned by uid {owner}, neither this user (uid {me}) nor root; copy it to a file you own"
    )]
    Owner { file: String, owner: u32, me: u32 },
    #[error("{file}: the file is empty")]
    Empty { file: String },
    #[error("{file}: {bytes} bytes, larger than the limit of {limit} bytes")]
    TooLarge {
        file: String,
        bytes: u64,
        limit: u64,
    },
    #[error("{file}: not a readable ONNX model ({reason})")]
    NotOnnx { file: String, reason: String },
    #[error(
        "{file}: the model must have one input of shape [1, {INPUT_LEN}] (f32 errors, newest first); it has {found}"
    )]
    WrongInput { file: String, found: String },
    #[error("{file}: the model must have one output of shape [1, 1] (κ); it has {found}")]
    WrongOutput { file: String, found: String },
    #[error(
        "{file}: `{META_OUTPUT}` = `{value}` is not a known output convention (use `kappa` or `squashed-action`)"
    )]
    BadMetadata { file: String, value: String },
    #[error("{file}: tract cannot run this model ({reason})")]
    Unsupported { file: String, reason: String },
    #[error("{file}: on the `{probe}` probe history the gain is {value}, not a finite number")]
    NonFinite {
        file: String,
        probe: &'static str,
        value: f32,
    },
    #[error("{file}: on the `{probe}` probe history the gain is {value}, outside [0, 1]{hint}")]
    OutOfRange {
        file: String,
        probe: &'static str,
        value: f32,
        hint: &'static str,
    },
    #[error(
        "{file}: inference takes {p99_us:.0} µs of CPU time at p99, over the budget of {budget_us:.0} µs"
    )]
    TooSlow {
        file: String,
        p99_us: f64,
        budget_us: f64,
    },
    #[error("inference failed: {0}")]
    Run(String),
}

/// The fixed probe histories every policy is checked on.
pub fn probes() -> Vec<(&'static str, [f32; INPUT_LEN])> {
    let mut ramp_up = [0.0; INPUT_LEN];
    let mut ramp_down = [0.0; INPUT_LEN];
    let mut alternating = [0.0; INPUT_LEN];
    for i in 0..INPUT_LEN {
        // Newest first: a ramp up has its largest error first.
        ramp_up[i] = 2.4 - 0.1 * i as f32;
        ramp_down[i] = 0.1 * i as f32;
        alternating[i] = if i % 2 == 0 { 1.0 } else { 0.0 };
    }
    let mut spike = [0.05; INPUT_LEN];
    spike[0] = 5.0;
    vec![
        ("zeros", [0.0; INPUT_LEN]),
        ("small", [0.05; INPUT_LEN]),
        ("zone", [0.3; INPUT_LEN]),
        ("large", [3.0; INPUT_LEN]),
        ("huge", [50.0; INPUT_LEN]),
        ("ramp up", ramp_up),
        ("ramp down", ramp_down),
        ("spike", spike),
        ("alternating", alternating),
    ]
}

/// A validated, optimised policy with its reusable inference state.
pub struct Policy {
    name: String,
    id: u64,
    convention: OutputConvention,
    metadata: Vec<(String, String)>,
    state: TypedSimpleState,
    input: Option<Tensor>,
    p99_us: f64,
}

impl std::fmt::Debug for Policy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Policy")
            .field("name", &self.name)
            .field("id", &format_args!("{:016x}", self.id))
            .field("convention", &self.convention)
            .finish()
    }
}

fn shape_of(vi: &tract_onnx::pb::ValueInfoProto) -> String {
    use tract_onnx::pb::tensor_shape_proto::dimension::Value;
    let dims = vi
        .r#type
        .as_ref()
        .and_then(|t| match &t.value {
            Some(tract_onnx::pb::type_proto::Value::TensorType(t)) => t.shape.as_ref(),
            _ => None,
        })
        .map(|s| {
            s.dim
                .iter()
                .map(|d| match &d.value {
                    Some(Value::DimValue(v)) => v.to_string(),
                    Some(Value::DimParam(p)) => p.clone(),
                    None => "?".into(),
                })
                .collect::<Vec<_>>()
        });
    match dims {
        Some(d) => format!("[{}]", d.join(", ")),
        None => "no declared shape".into(),
    }
}

/// True when a declared shape is compatible with `want` (symbolic dims accepted as batch).
fn shape_fits(vi: &tract_onnx::pb::ValueInfoProto, want: &[i64]) -> bool {
    use tract_onnx::pb::tensor_shape_proto::dimension::Value;
    let Some(tract_onnx::pb::type_proto::Value::TensorType(t)) =
        vi.r#type.as_ref().and_then(|t| t.value.as_ref())
    else {
        return false;
    };
    let Some(shape) = &t.shape else {
        return true; // undeclared: the typed model's facts decide
    };
    shape.dim.len() == want.len()
        && shape
            .dim
            .iter()
            .zip(want)
            .enumerate()
            .all(|(i, (d, w))| match &d.value {
                Some(Value::DimValue(v)) => v == w,
                Some(Value::DimParam(_)) | None => i == 0,
            })
}

impl Policy {
    /// Reads, checks and validates a policy file.
    ///
    /// Like ssh with its keys, a file that another user could have written is refused:
    /// writable by group or others, or owned by someone other than this user or root.
    /// The checks are made on the opened file, so the file read is the file checked.
    pub fn load_file(path: &Path, limits: &Limits) -> Result<Policy, PolicyError> {
        use std::io::Read;
        use std::os::unix::fs::MetadataExt;
        let file = path.display().to_string();
        let io = |e: std::io::Error| PolicyError::Io {
            file: file.clone(),
            reason: e.to_string(),
        };
        let mut handle = std::fs::File::open(path).map_err(io)?;
        let meta = handle.metadata().map_err(io)?;
        if !meta.is_file() {
            return Err(PolicyError::NotAFile {
                file,
                what: if meta.is_dir() {
                    "a directory".into()
                } else {
                    "not a regular file".into()
                },
            });
        }
        let mode = meta.mode() & 0o7777;
        if mode & 0o022 != 0 {
            let who = match (mode & 0o020 != 0, mode & 0o002 != 0) {
                (true, true) => "its group and all users",
                (true, false) => "its group",
                _ => "all users",
            };
            return Err(PolicyError::Writable { file, who, mode });
        }
        // SAFETY: geteuid has no preconditions and cannot fail.
        let me = unsafe { libc::geteuid() };
        if meta.uid() != me && meta.uid() != 0 {
            return Err(PolicyError::Owner {
                file,
                owner: meta.uid(),
                me,
            });
        }
        if meta.len() > limits.max_file_bytes {
            return Err(PolicyError::TooLarge {
                file,
                bytes: meta.len(),
                limit: limits.max_file_bytes,
            });
        }
        let mut bytes = Vec::with_capacity(meta.len() as usize);
        // The limit applies to what is read, too: the file may grow after the stat.
        handle
            .by_ref()
            .take(limits.max_file_bytes + 1)
            .read_to_end(&mut bytes)
            .map_err(io)?;
        if bytes.len() as u64 > limits.max_file_bytes {
            return Err(PolicyError::TooLarge {
                file,
                bytes: bytes.len() as u64,
                limit: limits.max_file_bytes,
            });
        }
        Policy::load_bytes(&bytes, &file, limits)
    }

    /// Checks and validates a policy from its bytes; `name` names it in errors.
    pub fn load_bytes(bytes: &[u8], name: &str, limits: &Limits) -> Result<Policy, PolicyError> {
        let file = name.to_owned();
        if bytes.is_empty() {
            return Err(PolicyError::Empty { file });
        }
        if bytes.len() as u64 > limits.max_file_bytes {
            return Err(PolicyError::TooLarge {
                file,
                bytes: bytes.len() as u64,
                limit: limits.max_file_bytes,
            });
        }
        let onnx = tract_onnx::onnx();
        let proto =
            onnx.proto_model_for_read(&mut &bytes[..])
                .map_err(|e| PolicyError::NotOnnx {
                    file: file.clone(),
                    reason: format!("{e:#}"),
                })?;
        let graph = proto.graph.as_ref().ok_or_else(|| PolicyError::NotOnnx {
            file: file.clone(),
            reason: "it has no graph".into(),
        })?;
        // Initializers may be listed as inputs in older exports: the real inputs are the rest.
        let inits: std::collections::HashSet<&str> =
            graph.initializer.iter().map(|t| t.name.as_str()).collect();
        let inputs: Vec<_> = graph
            .input
            .iter()
            .filter(|i| !inits.contains(i.name.as_str()))
            .collect();
        if inputs.len() != 1 || !shape_fits(inputs[0], &[1, INPUT_LEN as i64]) {
            return Err(PolicyError::WrongInput {
                file,
                found: inputs
                    .iter()
                    .map(|i| shape_of(i))
                    .collect::<Vec<_>>()
                    .join(", "),
            });
        }
        if graph.output.len() != 1 || !shape_fits(&graph.output[0], &[1, 1]) {
            return Err(PolicyError::WrongOutput {
                file,
                found: graph
                    .output
                    .iter()
                    .map(shape_of)
                    .collect::<Vec<_>>()
                    .join(", "),
            });
        }
        let metadata: Vec<(String, String)> = proto
            .metadata_props
            .iter()
            .map(|e| (e.key.clone(), e.value.clone()))
            .collect();
        let convention = match metadata
            .iter()
            .find(|(k, _)| k == META_OUTPUT)
            .map(|(_, v)| v.as_str())
        {
            None | Some("kappa") => OutputConvention::Kappa,
            Some("squashed-action") | Some("tanh") => OutputConvention::SquashedAction,
            Some(other) => {
                return Err(PolicyError::BadMetadata {
                    file,
                    value: other.to_owned(),
                });
            }
        };
        let unsupported = |e: TractError| PolicyError::Unsupported {
            file: file.clone(),
            reason: format!("{e:#}"),
        };
        let plan = onnx
            .model_for_proto_model(&proto)
            .and_then(|m| m.with_input_fact(0, f32::fact([1, INPUT_LEN]).into()))
            .and_then(|m| m.into_optimized())
            .and_then(|m| m.into_runnable())
            .map_err(unsupported)?;
        let out_shape = plan
            .model()
            .output_fact(0)
            .map(|f| format!("{:?}", f.shape))
            .unwrap_or_default();
        if plan.model().outputs.len() != 1
            || plan
                .model()
                .output_fact(0)
                .ok()
                .and_then(|f| f.shape.as_concrete().map(|s| s.to_vec()))
                != Some(vec![1, 1])
        {
            return Err(PolicyError::WrongOutput {
                file,
                found: out_shape,
            });
        }
        let state = plan.spawn().map_err(unsupported)?;
        let mut policy = Policy {
            name: file,
            id: policy_id(bytes),
            convention,
            metadata,
            state,
            input: Some(Tensor::zero::<f32>(&[1, INPUT_LEN]).map_err(unsupported_generic)?),
            p99_us: 0.0,
        };
        policy.validate(limits)?;
        Ok(policy)
    }

    fn validate(&mut self, limits: &Limits) -> Result<(), PolicyError> {
        let probes = probes();
        for (probe, h) in &probes {
            let k = self.raw_gain(h)?;
            if !k.is_finite() {
                return Err(PolicyError::NonFinite {
                    file: self.name.clone(),
                    probe,
                    value: k,
                });
            }
            if !(0.0..=1.0).contains(&k) {
                let undeclared = !self.metadata.iter().any(|(key, _)| key == META_OUTPUT);
                let hint = if undeclared && (-1.0..0.0).contains(&k) {
                    "; if the file outputs a squashed action in [-1, 1] (a Stable-Baselines3 \
                     export), declare it with the metadata `ar3n.output = squashed-action`"
                } else {
                    ""
                };
                return Err(PolicyError::OutOfRange {
                    file: self.name.clone(),
                    probe,
                    value: k,
                    hint,
                });
            }
        }
        // The policy's own cost over the probes, after a warm-up: the thread's CPU time, not
        // wall time, so that load on the machine does not refuse a good policy (the soak's
        // CPU-load fault made wall-clock p99 2.1–2.4 ms for a 0.1 ms policy). The best of up
        // to three rounds leaves out cache and frequency hiccups.
        let mut times = Vec::with_capacity(400);
        self.p99_us = f64::INFINITY;
        for _round in 0..3 {
            times.clear();
            for i in 0..450 {
                let h = &probes[i % probes.len()].1;
                let t = thread_cpu_ns();
                self.raw_gain(h)?;
                if i >= 50 {
                    times.push(thread_cpu_ns().saturating_sub(t) as f64 / 1e3);
                }
            }
            times.sort_by(f64::total_cmp);
            self.p99_us = self.p99_us.min(times[(times.len() * 99) / 100]);
            if self.p99_us <= limits.max_inference_us {
                break;
            }
        }
        if self.p99_us > limits.max_inference_us {
            return Err(PolicyError::TooSlow {
                file: self.name.clone(),
                p99_us: self.p99_us,
                budget_us: limits.max_inference_us,
            });
        }
        Ok(())
    }

    /// κ for one history under the file's convention, unchecked.
    fn raw_gain(&mut self, errors: &[f32; INPUT_LEN]) -> Result<f32, PolicyError> {
        let run = |e: TractError| PolicyError::Run(format!("{e:#}"));
        let mut input = self
            .input
            .take()
            .expect("the input tensor is returned after every run");
        input
            .to_plain_array_view_mut::<f32>()
            .map_err(run)?
            .as_slice_mut()
            .expect("a fresh tensor is contiguous")
            .copy_from_slice(errors);
        let out = self.state.run(tvec!(input.into_tvalue())).map_err(run)?;
        let v = *out[0]
            .to_plain_array_view::<f32>()
            .map_err(run)?
            .iter()
            .next()
            .ok_or_else(|| PolicyError::Run("empty output".into()))?;
        self.input = Some(Tensor::zero::<f32>(&[1, INPUT_LEN]).map_err(run)?);
        Ok(match self.convention {
            OutputConvention::Kappa => v,
            OutputConvention::SquashedAction => (v + 1.0) * 0.5,
        })
    }

    /// κ for one error history (cm, newest first). A non-finite or out-of-range result is
    /// an error: the caller keeps its previous gain.
    pub fn gain(&mut self, errors: &[f32; INPUT_LEN]) -> Result<f32, PolicyError> {
        let k = self.raw_gain(errors)?;
        if !k.is_finite() {
            return Err(PolicyError::NonFinite {
                file: self.name.clone(),
                probe: "live",
                value: k,
            });
        }
        if !(0.0..=1.0).contains(&k) {
            return Err(PolicyError::OutOfRange {
                file: self.name.clone(),
                probe: "live",
                value: k,
                hint: "",
            });
        }
        Ok(k)
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn id(&self) -> u64 {
        self.id
    }

    pub fn convention(&self) -> OutputConvention {
        self.convention
    }

    pub fn metadata(&self) -> &[(String, String)] {
        &self.metadata
    }

    /// The p99 inference time measured during validation, µs.
    pub fn validation_p99_us(&self) -> f64 {
        self.p99_us
    }
}

fn unsupported_generic(e: TractError) -> PolicyError {
    PolicyError::Run(format!("{e:#}"))
}

#[cfg(test)]
mod tests {
    use super::writer::{Head, seeded_mlp};
    use super::*;

    #[test]
    fn the_inference_budget_is_cpu_time_and_refuses_a_policy_over_it() {
        let bytes = writer::seeded_mlp(&[25, 32, 32, 32, 1], 3, writer::Head::Kappa)
            .to_onnx()
            .unwrap();
        let tight = Limits {
            max_inference_us: 0.001,
            ..Limits::default()
        };
        let e = Policy::load_bytes(&bytes, "tight", &tight)
            .err()
            .expect("over budget");
        assert!(
            matches!(e, PolicyError::TooSlow { .. }) && e.to_string().contains("CPU time"),
            "{e}"
        );
        let p = Policy::load_bytes(&bytes, "ok", &Limits::default()).unwrap();
        assert!(p.validation_p99_us() > 0.0 && p.validation_p99_us() < 2000.0);
    }

    #[test]
    fn a_written_policy_loads_and_matches_its_forward_pass() {
        for head in [Head::Kappa, Head::SquashedAction] {
            let mlp = seeded_mlp(&[25, 32, 32, 32, 1], 7, head);
            let bytes = mlp.to_onnx().unwrap();
            let mut p = Policy::load_bytes(&bytes, "test.onnx", &Limits::default()).unwrap();
            assert_eq!(p.id(), policy_id(&bytes));
            for (name, h) in probes() {
                let want = match head {
                    Head::Kappa => mlp.forward(&h),
                    Head::SquashedAction => (mlp.forward(&h) + 1.0) * 0.5,
                };
                let got = p.gain(&h).unwrap();
                assert!(
                    (got - want).abs() < 1e-5,
                    "{name}: tract {got} vs forward {want}"
                );
            }
        }
    }

    #[test]
    fn files_others_could_write_are_refused() {
        use std::os::unix::fs::PermissionsExt;
        let dir = std::env::temp_dir().join(format!("ar3n-perm-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("p.onnx");
        let bytes = seeded_mlp(&[25, 8, 1], 1, Head::Kappa).to_onnx().unwrap();
        write_file(&f, &bytes).unwrap();
        let l = Limits::default();
        assert_eq!(
            std::fs::metadata(&f).unwrap().permissions().mode() & 0o777,
            0o644
        );
        Policy::load_file(&f, &l).unwrap();
        for (mode, who) in [
            (0o664, "its group"),
            (0o646, "all users"),
            (0o666, "its group and all users"),
        ] {
            std::fs::set_permissions(&f, std::fs::Permissions::from_mode(mode)).unwrap();
            let e = Policy::load_file(&f, &l).err().unwrap().to_string();
            assert!(e.contains(who) && e.contains("chmod go-w"), "{mode:o}: {e}");
        }
        std::fs::set_permissions(&f, std::fs::Permissions::from_mode(0o644)).unwrap();
        // Owned by another user (only root can arrange that).
        if unsafe { libc::geteuid() } == 0 {
            let c = std::ffi::CString::new(f.to_str().unwrap()).unwrap();
            assert_eq!(unsafe { libc::chown(c.as_ptr(), 4242, 4242) }, 0);
            let e = Policy::load_file(&f, &l).err().unwrap().to_string();
            assert!(e.contains("owned by uid 4242"), "{e}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn bad_files_are_refused_with_their_own_reason() {
        let l = Limits::default();
        let name = "p.onnx";
        assert!(matches!(
            Policy::load_bytes(&[], name, &l),
            Err(PolicyError::Empty { .. })
        ));
        assert!(matches!(
            Policy::load_bytes(b"not onnx at all \x00\x01", name, &l),
            Err(PolicyError::NotOnnx { .. })
        ));
        let good = seeded_mlp(&[25, 8, 1], 1, Head::Kappa).to_onnx().unwrap();
        assert!(matches!(
            Policy::load_bytes(&good[..good.len() / 2], name, &l),
            Err(PolicyError::NotOnnx { .. })
        ));
        let wrong_in = seeded_mlp(&[24, 8, 1], 1, Head::Kappa).to_onnx().unwrap();
        let e = Policy::load_bytes(&wrong_in, name, &l).unwrap_err();
        assert!(matches!(e, PolicyError::WrongInput { .. }), "{e}");
        assert!(e.to_string().contains("[1, 24]"), "{e}");
        let tiny = Limits {
            max_file_bytes: 100,
            ..l
        };
        assert!(matches!(
            Policy::load_bytes(&good, name, &tiny),
            Err(PolicyError::TooLarge { .. })
        ));
        // A squashed-action network declared as κ outputs values below 0.
        let mut neg = seeded_mlp(&[25, 8, 1], 3, Head::SquashedAction);
        neg.layers[1].bias[0] = -5.0;
        neg.metadata.push((META_OUTPUT.into(), "kappa".into()));
        let bytes = neg.to_onnx().unwrap();
        let mut proto = tract_onnx::onnx()
            .proto_model_for_read(&mut &bytes[..])
            .unwrap();
        proto.metadata_props[0].value = "kappa".into();
        let relabelled = prost::Message::encode_to_vec(&proto);
        let e = Policy::load_bytes(&relabelled, name, &l).unwrap_err();
        assert!(matches!(e, PolicyError::OutOfRange { .. }), "{e}");
        // A model whose output is NaN whatever the input: one Gemm with a NaN bias, no
        // squashing (tract's tanh maps NaN to a finite value).
        let bytes = seeded_mlp(&[25, 8, 1], 4, Head::Kappa).to_onnx().unwrap();
        let single = seeded_mlp(&[25, 1], 4, Head::Kappa).to_onnx().unwrap();
        let mut nan = tract_onnx::onnx()
            .proto_model_for_read(&mut &single[..])
            .unwrap();
        let g = nan.graph.as_mut().unwrap();
        g.node.truncate(1);
        g.node[0].output[0] = "kappa".into();
        g.initializer
            .iter_mut()
            .find(|t| t.name == "b0")
            .unwrap()
            .float_data[0] = f32::NAN;
        let e = Policy::load_bytes(&prost::Message::encode_to_vec(&nan), name, &l).unwrap_err();
        assert!(
            matches!(e, PolicyError::NonFinite { probe: "zeros", .. }),
            "{e}"
        );
        // A model declaring two outputs' worth of shape.
        let mut two = tract_onnx::onnx()
            .proto_model_for_read(&mut &bytes[..])
            .unwrap();
        let out = &mut two.graph.as_mut().unwrap().output[0];
        if let Some(tract_onnx::pb::type_proto::Value::TensorType(t)) =
            out.r#type.as_mut().and_then(|t| t.value.as_mut())
        {
            t.shape.as_mut().unwrap().dim[1].value =
                Some(tract_onnx::pb::tensor_shape_proto::dimension::Value::DimValue(2));
        }
        let e = Policy::load_bytes(&prost::Message::encode_to_vec(&two), name, &l).unwrap_err();
        assert!(
            matches!(e, PolicyError::WrongOutput { .. }) && e.to_string().contains("[1, 2]"),
            "{e}"
        );
        // The same network with no declaration at all: the refusal says how to declare it.
        let mut bare = proto.clone();
        bare.metadata_props.clear();
        let e = Policy::load_bytes(&prost::Message::encode_to_vec(&bare), name, &l).unwrap_err();
        assert!(
            e.to_string().contains("ar3n.output = squashed-action"),
            "{e}"
        );
        proto.metadata_props[0].value = "logits".into();
        let e = Policy::load_bytes(&prost::Message::encode_to_vec(&proto), name, &l).unwrap_err();
        assert!(matches!(e, PolicyError::BadMetadata { .. }), "{e}");
    }
}
