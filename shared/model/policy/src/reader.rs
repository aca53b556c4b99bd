//! MLP policy files read back into their layers: what a fine-tune starts from and anchors to
//! (issue 24's personalisation of the generalist).
//!
//! Only the layout [`writer`](crate::writer) writes is read (Gemm with transB = 1, Relu
//! between, Tanh, then Add 1 and Mul ½ for a κ head): a file of another layout, such as a
//! Stable-Baselines3 export, still runs in the policy daemon but cannot be fine-tuned, and
//! says so by the node that does not fit.

use crate::writer::{Dense, Head, Mlp};
use crate::{DecodeError, META_OUTPUT};
use tract_onnx::pb;

/// Why a file is not an MLP of the writer's layout.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("not an ONNX file: {0}")]
    Decode(#[from] DecodeError),
    #[error(
        "not an MLP of the layout ar3n-trainer writes (node {node}, {op}): {why}; only policies ar3n trained can be fine-tuned"
    )]
    Layout {
        node: usize,
        op: String,
        why: String,
    },
    #[error("the network read back is not valid: {0}")]
    Invalid(#[from] crate::writer::WriteError),
}

/// Reads the layers, head and metadata of an MLP policy file.
pub fn read_mlp(bytes: &[u8]) -> Result<Mlp, ReadError> {
    let model = crate::decode(bytes)?;
    let graph = model.graph.as_ref().ok_or_else(|| ReadError::Layout {
        node: 0,
        op: "-".into(),
        why: "the file has no graph".into(),
    })?;
    let init = |name: &str| graph.initializer.iter().find(|t| t.name == name);
    let mut layers = Vec::new();
    let mut x = graph
        .input
        .first()
        .map(|i| i.name.clone())
        .unwrap_or_default();
    let mut head = None;
    // Layers alternate: Gemm, then Relu (another layer follows) or Tanh (the head).
    let mut after_gemm = false;
    let nodes = &graph.node;
    let mut i = 0;
    while i < nodes.len() {
        let n = &nodes[i];
        let bad = |why: String| ReadError::Layout {
            node: i,
            op: n.op_type.clone(),
            why,
        };
        if n.input.first() != Some(&x) {
            return Err(bad(format!(
                "does not take the previous node's output `{x}`"
            )));
        }
        match (n.op_type.as_str(), &head) {
            ("Gemm", None) if !after_gemm => {
                // transB = 1; alpha and beta, if given, 1; nothing else.
                let plain = n.attribute.iter().all(|a| match a.name.as_str() {
                    "transB" => a.i == 1,
                    "alpha" | "beta" => a.f == 1.0,
                    _ => false,
                });
                let trans_b = n.attribute.iter().any(|a| a.name == "transB");
                if !trans_b || !plain || n.input.len() != 3 {
                    return Err(bad(
                        "a layer must be Gemm(x, W, b) with transB = 1 only".into()
                    ));
                }
                let (w, b) = match (init(&n.input[1]), init(&n.input[2])) {
                    (Some(w), Some(b)) => (w, b),
                    _ => return Err(bad("its weight and bias must be initializers".into())),
                };
                if w.dims.len() != 2 || b.dims.len() != 1 || w.dims[0] != b.dims[0] {
                    return Err(bad(format!(
                        "weight {:?} and bias {:?} are not [out, in] and [out]",
                        w.dims, b.dims
                    )));
                }
                layers.push(Dense {
                    inputs: w.dims[1] as usize,
                    outputs: w.dims[0] as usize,
                    weight: floats(w).map_err(|e| bad(e.to_string()))?,
                    bias: floats(b).map_err(|e| bad(e.to_string()))?,
                });
            }
            ("Relu", None) if after_gemm => {}
            ("Tanh", None) if after_gemm => head = Some(Head::SquashedAction),
            ("Add", Some(Head::SquashedAction)) => {
                let scaled = nodes.get(i + 1).filter(|m| m.op_type == "Mul");
                let constant = |name: Option<&String>, v: f32| {
                    name.and_then(|n| init(n))
                        .and_then(|t| floats(t).ok())
                        .is_some_and(|d| d == [v])
                };
                match scaled {
                    Some(m)
                        if constant(n.input.get(1), 1.0)
                            && m.input.first() == n.output.first()
                            && constant(m.input.get(1), 0.5)
                            && i + 2 == nodes.len() =>
                    {
                        head = Some(Head::Kappa);
                        x = m.output.first().cloned().unwrap_or_default();
                        i += 2;
                        continue;
                    }
                    _ => return Err(bad("after Tanh only Add 1 then Mul 0.5 may follow".into())),
                }
            }
            _ => return Err(bad("unexpected here".into())),
        }
        after_gemm = n.op_type == "Gemm";
        x = n.output.first().cloned().unwrap_or_default();
        i += 1;
    }
    let head = head.ok_or_else(|| ReadError::Layout {
        node: nodes.len(),
        op: "-".into(),
        why: "the graph does not end in Tanh".into(),
    })?;
    if graph.output.first().map(|o| &o.name) != Some(&x) {
        return Err(ReadError::Layout {
            node: nodes.len(),
            op: "-".into(),
            why: "the graph's output is not the last node's".into(),
        });
    }
    let mlp = Mlp {
        layers,
        head,
        metadata: model
            .metadata_props
            .iter()
            .filter(|m| m.key != META_OUTPUT)
            .map(|m| (m.key.clone(), m.value.clone()))
            .collect(),
    };
    mlp.to_onnx()?;
    Ok(mlp)
}

/// An initializer whose values cannot be read as the layer's.
#[derive(Debug, PartialEq, thiserror::Error)]
enum TensorError {
    #[error("initializer `{0}` is not f32")]
    NotF32(String),
    #[error("initializer `{name}` has {values} values for dims {dims:?}")]
    Count {
        name: String,
        values: usize,
        dims: Vec<i64>,
    },
}

/// A float tensor's values, from `float_data` or little-endian `raw_data`.
fn floats(t: &pb::TensorProto) -> Result<Vec<f32>, TensorError> {
    if t.data_type != pb::tensor_proto::DataType::Float as i32 {
        return Err(TensorError::NotF32(t.name.clone()));
    }
    let n: i64 = t.dims.iter().product();
    let v: Vec<f32> = if !t.float_data.is_empty() {
        t.float_data.clone()
    } else {
        t.raw_data
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect()
    };
    if v.len() as i64 != n {
        return Err(TensorError::Count {
            name: t.name.clone(),
            values: v.len(),
            dims: t.dims.clone(),
        });
    }
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::writer::{nan_bias_model, seeded_mlp};

    #[test]
    fn a_written_mlp_reads_back_as_itself_with_either_head() {
        for head in [Head::Kappa, Head::SquashedAction] {
            let mut m = seeded_mlp(&[25, 32, 32, 32, 1], 9, head);
            m.metadata = vec![("ar3n.seed".into(), "9".into())];
            let back = read_mlp(&m.to_onnx().unwrap()).unwrap();
            assert_eq!(back, m);
        }
    }

    #[test]
    fn the_shipped_policy_reads_back_and_computes_what_tract_computes() {
        let file = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../../policies/ar3n-default.onnx"
        );
        let bytes = std::fs::read(file).unwrap();
        let mlp = read_mlp(&bytes).unwrap();
        assert_eq!(mlp.head, Head::Kappa);
        assert_eq!(
            mlp.layers.iter().map(|l| l.outputs).collect::<Vec<_>>(),
            [32, 32, 32, 1]
        );
        let mut p =
            crate::Policy::load_bytes(&bytes, "shipped", &crate::Limits::default()).unwrap();
        for (name, probe) in crate::probes() {
            let want = p.gain(&probe).unwrap();
            let got = mlp.forward(&probe);
            assert!(
                (want - got).abs() < 1e-5,
                "{name}: tract {want}, read back {got}"
            );
        }
    }

    #[test]
    fn other_layouts_are_refused_by_the_node_that_does_not_fit() {
        let err = read_mlp(&nan_bias_model()).unwrap_err();
        assert!(err.to_string().contains("does not end in Tanh"), "{err}");
        let err = read_mlp(b"not onnx").unwrap_err();
        assert!(matches!(err, ReadError::Decode(_)), "{err}");
        // A Relu straight after the input: no layer before it.
        let mut proto =
            crate::decode(&seeded_mlp(&[25, 4, 1], 1, Head::Kappa).to_onnx().unwrap()).unwrap();
        let g = proto.graph.as_mut().unwrap();
        g.node.swap(0, 1);
        let err = read_mlp(&crate::encode(&proto)).unwrap_err();
        assert!(err.to_string().contains("node 0, Relu"), "{err}");
        // Two layers with no Relu between them: another function, refused.
        let mut proto =
            crate::decode(&seeded_mlp(&[25, 4, 1], 1, Head::Kappa).to_onnx().unwrap()).unwrap();
        let g = proto.graph.as_mut().unwrap();
        let relu = g.node.iter().position(|n| n.op_type == "Relu").unwrap();
        let out = g.node[relu].input[0].clone();
        g.node.remove(relu);
        g.node[relu].input[0] = out;
        let err = read_mlp(&crate::encode(&proto)).unwrap_err();
        assert!(err.to_string().contains("Gemm): unexpected here"), "{err}");
    }
}
