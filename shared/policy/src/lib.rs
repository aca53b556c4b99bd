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

/// Most bytes the intermediate tensors of one inference may take together. Tract sizes them
/// from the graph's shapes, which a file of a few hundred bytes can make as large as it
/// likes (25 errors → outer products → 10¹¹ values): the optimised model's shapes are
/// checked against this before anything runs. An MLP policy needs a few kilobytes.
pub const MAX_ACTIVATION_BYTES: usize = 16 << 20;

/// Multiply-adds per inference allowed for each µs of the inference budget (the default
/// budget at least): 10⁵, what a core doing 100 GFMA/s (beyond any CPU this runs on) gets
/// through in a µs. A model above it cannot meet the budget, and one inference of it can
/// take seconds (a [1025, 1025] matrix squared from the 25 errors is 10⁹ multiply-adds): it
/// is refused before it runs. Below it, the measured latency decides.
pub const MAX_FMAS_PER_BUDGET_US: f64 = 1e5;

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

/// Refuses what tract would evaluate while loading, before any size can be checked.
///
/// Tract's analysis computes every node whose inputs are all known constants (initializers,
/// `Constant`s, the `Shape` of the input), whatever the size of the result: a
/// `ConstantOfShape` of [40000, 40000] or the sum of a [40000, 1] and a [1, 40000]
/// initializer is 6.4 GB from a small file. An exported policy has its constants folded
/// (as `torch.onnx.export` does by default), so such a node is refused, as is control flow
/// (subgraphs); `Identity` of a constant (shared weights) passes, as tract does not copy it.
fn check_constant_nodes(graph: &tract_onnx::pb::GraphProto) -> Result<(), String> {
    let mut constant: std::collections::HashSet<&str> =
        graph.initializer.iter().map(|t| t.name.as_str()).collect();
    constant.extend(
        graph
            .sparse_initializer
            .iter()
            .filter_map(|t| t.values.as_ref().map(|v| v.name.as_str())),
    );
    // Constant sources regardless of node order; `Identity` passes constness on.
    loop {
        let before = constant.len();
        for n in &graph.node {
            let source = matches!(n.op_type.as_str(), "Constant" | "Shape" | "Size")
                || (n.op_type == "Identity"
                    && n.input.iter().all(|i| constant.contains(i.as_str())));
            if source {
                constant.extend(n.output.iter().map(String::as_str));
            }
        }
        if constant.len() == before {
            break;
        }
    }
    for (i, n) in graph.node.iter().enumerate() {
        let shown = || {
            if n.name.is_empty() {
                format!("node {i} (`{}`)", n.op_type)
            } else {
                format!("node `{}` (`{}`)", n.name, n.op_type)
            }
        };
        if n.attribute
            .iter()
            .any(|a| a.g.is_some() || !a.graphs.is_empty())
        {
            return Err(format!(
                "{} has a subgraph; control flow is not accepted in a policy",
                shown()
            ));
        }
        let all_constant = n
            .input
            .iter()
            .filter(|i| !i.is_empty())
            .all(|i| constant.contains(i.as_str()));
        if all_constant && !matches!(n.op_type.as_str(), "Constant" | "Identity") {
            return Err(format!(
                "{} computes only from constants, which tract would evaluate while loading \
                 whatever their size; fold constants when exporting (torch.onnx.export does by default)",
                shown()
            ));
        }
    }
    Ok(())
}

/// Bytes of the optimised model's intermediate tensors, all of them at once (constants are
/// excluded: the file holds them); `Err` names a node whose shape is not fixed.
fn activation_bytes(model: &TypedModel) -> Result<usize, String> {
    let mut total = 0usize;
    for node in model.nodes() {
        for o in &node.outputs {
            if o.fact.konst.is_some() {
                continue;
            }
            let Some(shape) = o.fact.shape.as_concrete() else {
                return Err(format!(
                    "the shape {:?} of node `{}` is not fixed",
                    o.fact.shape, node.name
                ));
            };
            let bytes = shape
                .iter()
                .fold(o.fact.datum_type.size_of(), |a, &d| a.saturating_mul(d));
            total = total.saturating_add(bytes);
        }
    }
    Ok(total)
}

/// Multiply-adds and divisions of one inference of the optimised model, as tract counts
/// them; `Err` names a node whose count is not fixed.
fn inference_fmas(model: &TypedModel) -> Result<f64, String> {
    let mut total = 0.0;
    for node in model.nodes() {
        let inputs = model
            .node_input_facts(node.id)
            .map_err(|e| format!("{e:#}"))?;
        let costs = node.op.cost(&inputs).map_err(|e| format!("{e:#}"))?;
        for (cost, n) in costs {
            if !cost.is_compute() {
                continue;
            }
            let n = n
                .to_i64()
                .map_err(|_| format!("the cost {n} of node `{}` is not fixed", node.name))?;
            total += n as f64;
        }
    }
    Ok(total)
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
        // tract looks the outputs up by name and panics on one that nothing produces.
        let produced = |name: &str| {
            !name.is_empty()
                && (graph.input.iter().any(|i| i.name == name)
                    || graph.initializer.iter().any(|t| t.name == name)
                    || graph
                        .node
                        .iter()
                        .any(|n| n.output.iter().any(|o| o == name)))
        };
        if let Some(o) = graph.output.iter().find(|o| !produced(&o.name)) {
            return Err(PolicyError::NotOnnx {
                file,
                reason: format!("the graph's output `{}` is produced by no node", o.name),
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
        check_constant_nodes(graph).map_err(|reason| PolicyError::Unsupported {
            file: file.clone(),
            reason,
        })?;
        let optimized = onnx
            .model_for_proto_model(&proto)
            .and_then(|m| m.with_input_fact(0, f32::fact([1, INPUT_LEN]).into()))
            .and_then(|m| m.into_optimized())
            .map_err(unsupported)?;
        match activation_bytes(&optimized) {
            Ok(b) if b <= MAX_ACTIVATION_BYTES => {}
            Ok(b) => {
                return Err(PolicyError::Unsupported {
                    file,
                    reason: format!(
                        "one inference would hold {b} bytes of intermediate tensors, more \
                         than the limit of {MAX_ACTIVATION_BYTES}"
                    ),
                });
            }
            Err(reason) => return Err(PolicyError::Unsupported { file, reason }),
        }
        let max_fmas = MAX_FMAS_PER_BUDGET_US
            * limits
                .max_inference_us
                .max(Limits::default().max_inference_us);
        match inference_fmas(&optimized) {
            Ok(n) if n <= max_fmas => {}
            Ok(n) => {
                return Err(PolicyError::Unsupported {
                    file,
                    reason: format!(
                        "one inference needs {n:.3e} multiply-adds, more than any CPU does \
                         within the budget of {} µs (at most {max_fmas:.3e})",
                        max_fmas / MAX_FMAS_PER_BUDGET_US
                    ),
                });
            }
            Err(reason) => return Err(PolicyError::Unsupported { file, reason }),
        }
        let plan = optimized.into_runnable().map_err(unsupported)?;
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
        //
        // A round ends as soon as its p99 must be over the budget (4 of its 400 timings are),
        // taking the least of those 4 as its p99 (a lower bound), and only the first round
        // warms up: a model far over the budget costs ~70 inferences, not 1359.
        const TIMED: usize = 400;
        let over_at = TIMED - (TIMED * 99) / 100;
        let mut times = Vec::with_capacity(TIMED);
        self.p99_us = f64::INFINITY;
        for round in 0..3 {
            times.clear();
            let warm_up = if round == 0 { 50 } else { 0 };
            let mut over = Vec::with_capacity(over_at);
            for i in 0..warm_up + TIMED {
                let h = &probes[i % probes.len()].1;
                let t = thread_cpu_ns();
                self.raw_gain(h)?;
                if i >= warm_up {
                    let us = thread_cpu_ns().saturating_sub(t) as f64 / 1e3;
                    times.push(us);
                    if us > limits.max_inference_us {
                        over.push(us);
                        if over.len() == over_at {
                            break;
                        }
                    }
                }
            }
            let p99 = if over.len() == over_at {
                over.iter().copied().fold(f64::INFINITY, f64::min)
            } else {
                times.sort_by(f64::total_cmp);
                times[(times.len() * 99) / 100]
            };
            self.p99_us = self.p99_us.min(p99);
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

    /// Found by the `policy` fuzz target (artifact crash-eb7d1553…, 147 bytes, mutated from
    /// the `control` seed): the graph's output `kappa` is produced by no node (the Sigmoid
    /// writes `kapp'`), and tract-onnx 0.23.10 panicked (`no entry found for key`,
    /// model.rs:192) instead of returning an error.
    #[test]
    fn an_output_no_node_produces_is_refused_not_a_panic() {
        const CRASH: &str = "08083a88010a350a066572726f7273120165220a5265647563654d65616e2a0b0a04617865734001a001072a\
            0f0a086b65327064696d731801a001020a130a016512056b6170702722075369676d6f69641207636f6e7472\
            6f6c5a180a066572726f7273120e0a0c080112080a0208010a02081962170a056b61707061120e0a0c080112\
            080a0208010a02080142040a00100d";
        match Policy::load_bytes(&unhex(CRASH), "fuzz.onnx", &Limits::default()) {
            Err(e @ PolicyError::NotOnnx { .. }) => {
                assert!(
                    e.to_string()
                        .contains("output `kappa` is produced by no node"),
                    "{e}"
                )
            }
            other => panic!("{other:?}"),
        }
    }

    fn unhex(s: &str) -> Vec<u8> {
        (0..s.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
            .collect()
    }

    // Hand-written models (onnx 1.23.2's helper) run through the `policy` fuzz target
    // (tests/fuzz): each one aborted it (out of memory) or took minutes, from a few hundred
    // bytes that max_file_bytes does not stop.
    /// `const_of_shape.onnx`, 298 bytes.
    const CONST_OF_SHAPE: &str = "08083a9f020a380a0573686170651203626967220f436f6e7374616e744f6653686170652a190a0576616c75\
            652a0d08011001220400000000420176a001040a250a0362696712016d220a5265647563654d65616e2a0f0a\
            086b65657064696d731801a001020a350a066572726f7273120165220a5265647563654d65616e2a0b0a0461\
            7865734001a001072a0f0a086b65657064696d731801a001020a0e0a01650a016d12017a22034d756c0a130a\
            017a12056b6170706122075369676d6f6964120e636f6e73745f6f665f73686170652a1d0802100742057368\
            6170654a10409c000000000000409c0000000000005a180a066572726f7273120e0a0c080112080a0208010a\
            02081962170a056b61707061120e0a0c080112080a0208010a02080142040a00100d";

    /// `outer_products.onnx`, 481 bytes.
    const OUTER_PRODUCTS: &str = "08083ad6030a260a066572726f72731202743022095472616e73706f73652a0d0a047065726d40014000a001\
            070a180a0274300a066572726f727312026f3022064d61744d756c0a170a026f300a047273316d1202663022\
            07526573686170650a220a0266301202743122095472616e73706f73652a0d0a047065726d40014000a00107\
            0a140a0274310a02663012026f3122064d61744d756c0a170a026f310a047273316d12026631220752657368\
            6170650a220a0266311202743222095472616e73706f73652a0d0a047065726d40014000a001070a140a0274\
            320a02663112026f3222064d61744d756c0a170a026f320a047273316d120266322207526573686170650a25\
            0a0266321202725f220a5265647563654d65616e2a0f0a086b65657064696d731800a001020a170a02725f0a\
            047273313112026d5f2207526573686170650a140a026d5f12056b6170706122075369676d6f6964120e6f75\
            7465725f70726f64756374732a1c0802100742047273316d4a100100000000000000ffffffffffffffff2a1c\
            080210074204727331314a10010000000000000001000000000000005a180a066572726f7273120e0a0c0801\
            12080a0208010a02081962170a056b61707061120e0a0c080112080a0208010a02080142040a00100d";

    /// `shape_concat.onnx`, 1412 bytes.
    const SHAPE_CONCAT: &str = "08083af90a0a130a066572726f727312027330220553686170650a210a0273300a027330120273312206436f\
            6e6361742a0b0a04617869731800a001020a210a0273310a027331120273322206436f6e6361742a0b0a0461\
            7869731800a001020a210a0273320a027332120273332206436f6e6361742a0b0a04617869731800a001020a\
            210a0273330a027333120273342206436f6e6361742a0b0a04617869731800a001020a210a0273340a027334\
            120273352206436f6e6361742a0b0a04617869731800a001020a210a0273350a027335120273362206436f6e\
            6361742a0b0a04617869731800a001020a210a0273360a027336120273372206436f6e6361742a0b0a046178\
            69731800a001020a210a0273370a027337120273382206436f6e6361742a0b0a04617869731800a001020a21\
            0a0273380a027338120273392206436f6e6361742a0b0a04617869731800a001020a220a0273390a02733912\
            037331302206436f6e6361742a0b0a04617869731800a001020a240a037331300a0373313012037331312206\
            436f6e6361742a0b0a04617869731800a001020a240a037331310a0373313112037331322206436f6e636174\
            2a0b0a04617869731800a001020a240a037331320a0373313212037331332206436f6e6361742a0b0a046178\
            69731800a001020a240a037331330a0373313312037331342206436f6e6361742a0b0a04617869731800a001\
            020a240a037331340a0373313412037331352206436f6e6361742a0b0a04617869731800a001020a240a0373\
            31350a0373313512037331362206436f6e6361742a0b0a04617869731800a001020a240a037331360a037331\
            3612037331372206436f6e6361742a0b0a04617869731800a001020a240a037331370a037331371203733138\
            2206436f6e6361742a0b0a04617869731800a001020a240a037331380a0373313812037331392206436f6e63\
            61742a0b0a04617869731800a001020a240a037331390a0373313912037332302206436f6e6361742a0b0a04\
            617869731800a001020a240a037332300a0373323012037332312206436f6e6361742a0b0a04617869731800\
            a001020a240a037332310a0373323112037332322206436f6e6361742a0b0a04617869731800a001020a240a\
            037332320a0373323212037332332206436f6e6361742a0b0a04617869731800a001020a240a037332330a03\
            73323312037332342206436f6e6361742a0b0a04617869731800a001020a240a037332340a03733234120373\
            32352206436f6e6361742a0b0a04617869731800a001020a240a037332350a0373323512037332362206436f\
            6e6361742a0b0a04617869731800a001020a240a037332360a0373323612037332372206436f6e6361742a0b\
            0a04617869731800a001020a240a037332370a0373323712037332382206436f6e6361742a0b0a0461786973\
            1800a001020a240a037332380a0373323812037332392206436f6e6361742a0b0a04617869731800a001020a\
            240a037332390a0373323912037333302206436f6e6361742a0b0a04617869731800a001020a1a0a03733330\
            120273662204436173742a090a02746f1801a001020a250a0273661202736d220a5265647563654d65616e2a\
            0f0a086b65657064696d731801a001020a140a066572726f72730a02736d12017822034d756c0a240a017812\
            02725f220a5265647563654d65616e2a0f0a086b65657064696d731800a001020a170a02725f0a0472733131\
            12026d5f2207526573686170650a140a026d5f12056b6170706122075369676d6f6964120c73686170655f63\
            6f6e6361742a1c080210074204727331314a10010000000000000001000000000000005a180a066572726f72\
            73120e0a0c080112080a0208010a02081962170a056b61707061120e0a0c080112080a0208010a0208014204\
            0a00100d";

    /// `slow_matmul.onnx`, 672 bytes.
    const SLOW_MATMUL: &str = "08083a95050ae3020a066572726f72730a066572726f72730a066572726f72730a066572726f72730a066572\
            726f72730a066572726f72730a066572726f72730a066572726f72730a066572726f72730a066572726f7273\
            0a066572726f72730a066572726f72730a066572726f72730a066572726f72730a066572726f72730a066572\
            726f72730a066572726f72730a066572726f72730a066572726f72730a066572726f72730a066572726f7273\
            0a066572726f72730a066572726f72730a066572726f72730a066572726f72730a066572726f72730a066572\
            726f72730a066572726f72730a066572726f72730a066572726f72730a066572726f72730a066572726f7273\
            0a066572726f72730a066572726f72730a066572726f72730a066572726f72730a066572726f72730a066572\
            726f72730a066572726f72730a066572726f72730a066572726f72731204776964652206436f6e6361742a0b\
            0a04617869731801a001020a260a0477696465120474616c6c22095472616e73706f73652a0d0a047065726d\
            40014000a001070a180a0474616c6c0a04776964651202737122064d61744d756c0a150a0273710a02737112\
            0373713222064d61744d756c0a250a03737132120172220a5265647563654d65616e2a0f0a086b6565706469\
            6d731800a001020a150a01720a047273313112016d2207526573686170650a110a016d0a047a65726f12017a\
            22034d756c0a130a017a12056b6170706122075369676d6f6964120b736c6f775f6d61746d756c2a1c080210\
            074204727331314a10010000000000000001000000000000002a100801100142047a65726f4a046042a20d5a\
            180a066572726f7273120e0a0c080112080a0208010a02081962170a056b61707061120e0a0c080112080a02\
            08010a02080142040a00100d";

    /// `broadcast_small.onnx`, 309 bytes.
    const BROADCAST_SMALL: &str = "08083aaa020a0f0a01410a01421202616222034164640a260a026162120361626d220a5265647563654d6561\
            6e2a0f0a086b65657064696d731801a001020a150a066572726f72730a0361626d12017822034164640a240a\
            01781202725f220a5265647563654d65616e2a0f0a086b65657064696d731800a001020a170a02725f0a0472\
            73313112026d5f2207526573686170650a140a026d5f12056b6170706122075369676d6f6964121062726f61\
            64636173745f636f6e7374732a0f0801080110014201414a04000000002a0f0801080110014201424a040000\
            00002a1c080210074204727331314a10010000000000000001000000000000005a180a066572726f7273120e\
            0a0c080112080a0208010a02081962170a056b61707061120e0a0c080112080a0208010a02080142040a0010\
            0d";

    /// `identity_weights.onnx`, 360 bytes.
    const IDENTITY_WEIGHTS: &str = "08083add020a110a01571202773022084964656e746974790a120a0277301202773122084964656e74697479\
            0a120a0277311202773222084964656e746974790a120a0277321202773322084964656e746974790a120a02\
            77331202773422084964656e746974790a120a0277341202773522084964656e746974790a180a066572726f\
            72730a02773512026d6d22064d61744d756c0a140a026d6d12056b6170706122075369676d6f696412106964\
            656e746974795f776569676874732a6f0819080110014201574a640ad7233c0ad7233c0ad7233c0ad7233c0a\
            d7233c0ad7233c0ad7233c0ad7233c0ad7233c0ad7233c0ad7233c0ad7233c0ad7233c0ad7233c0ad7233c0a\
            d7233c0ad7233c0ad7233c0ad7233c0ad7233c0ad7233c0ad7233c0ad7233c0ad7233c0ad7233c5a180a0665\
            72726f7273120e0a0c080112080a0208010a02081962170a056b61707061120e0a0c080112080a0208010a02\
            080142040a00100d";

    fn refusal(bytes: &[u8]) -> String {
        match Policy::load_bytes(bytes, "evil.onnx", &Limits::default()) {
            Err(e @ PolicyError::Unsupported { .. }) => e.to_string(),
            other => panic!("{other:?}"),
        }
    }

    /// tract evaluated a `ConstantOfShape` of [40000, 40000] while loading: 6.4 GB.
    #[test]
    fn constant_of_a_huge_shape_is_refused_before_tract_evaluates_it() {
        let e = refusal(&unhex(CONST_OF_SHAPE));
        assert!(
            e.contains("`ConstantOfShape`") && e.contains("only from constants"),
            "{e}"
        );
    }

    /// The sum of a [40000, 1] and a [1, 40000] initializer, folded while loading: 6.4 GB
    /// from a 320 kB file.
    #[test]
    fn a_broadcast_of_constants_is_refused_before_tract_evaluates_it() {
        let mut m = decode(&unhex(BROADCAST_SMALL)).unwrap();
        for t in &mut m.graph.as_mut().unwrap().initializer {
            let dims = match t.name.as_str() {
                "A" => vec![40000, 1],
                "B" => vec![1, 40000],
                _ => continue,
            };
            t.dims = dims;
            t.raw_data = vec![0; 40000 * 4];
        }
        let e = refusal(&encode(&m));
        assert!(
            e.contains("node 0 (`Add`)") && e.contains("only from constants"),
            "{e}"
        );
    }

    /// `Shape` of the input, doubled 30 times by `Concat`: 4 GB of constants while loading.
    #[test]
    fn constants_derived_from_the_input_shape_are_refused() {
        let e = refusal(&unhex(SHAPE_CONCAT));
        assert!(
            e.contains("`Concat`") && e.contains("only from constants"),
            "{e}"
        );
    }

    /// Outer products of the errors with themselves: 10¹¹ values on the first inference.
    #[test]
    fn intermediate_tensors_are_bounded_before_anything_runs() {
        let e = refusal(&unhex(OUTER_PRODUCTS));
        assert!(e.contains("bytes of intermediate tensors"), "{e}");
    }

    /// A [1025, 1025] matrix squared on each inference: 10⁹ multiply-adds, and validation
    /// took minutes before refusing it as too slow.
    #[test]
    fn a_model_beyond_any_cpu_within_the_budget_is_refused_unrun() {
        let e = refusal(&unhex(SLOW_MATMUL));
        assert!(e.contains("multiply-adds"), "{e}");
    }

    /// What the checks must keep accepting: `Identity` of a weight, as torch exports a
    /// shared parameter.
    #[test]
    fn identity_of_a_weight_still_loads() {
        let mut p =
            Policy::load_bytes(&unhex(IDENTITY_WEIGHTS), "id.onnx", &Limits::default()).unwrap();
        assert!((p.gain(&[0.0; INPUT_LEN]).unwrap() - 0.5).abs() < 1e-6);
    }
}
