//! Graph checks: the static guards on the ONNX graph before tract sees it (its interface,
//! finite constants, no control flow, a bound on what tract evaluates while loading) and on
//! the optimised model before anything runs (intermediate tensors, multiply-adds).

mod fact;
mod finite;
mod folding;
mod indexing;
mod shapes;
mod values;

use crate::{INPUT_LEN, Limits, MAX_ACTIVATION_BYTES, MAX_FMAS_PER_BUDGET_US, PolicyError};
use tract_onnx::pb;
use tract_onnx::prelude::*;

/// A node as errors name it: `node `name` (`Op`)`, or by its index when it has no name.
pub(crate) fn shown(i: usize, n: &pb::NodeProto) -> String {
    if n.name.is_empty() {
        format!("node {i} (`{}`)", n.op_type)
    } else {
        format!("node `{}` (`{}`)", n.name, n.op_type)
    }
}

fn shape_of(vi: &pb::ValueInfoProto) -> String {
    use pb::tensor_shape_proto::dimension::Value;
    let dims = vi
        .r#type
        .as_ref()
        .and_then(|t| match &t.value {
            Some(pb::type_proto::Value::TensorType(t)) => t.shape.as_ref(),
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
fn shape_fits(vi: &pb::ValueInfoProto, want: &[i64]) -> bool {
    use pb::tensor_shape_proto::dimension::Value;
    let Some(pb::type_proto::Value::TensorType(t)) =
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

/// One input `[1, 25]`, one output `[1, 1]`, and an output something produces.
pub(crate) fn check_interface(graph: &pb::GraphProto, file: &str) -> Result<(), PolicyError> {
    let file = file.to_owned();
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
    Ok(())
}

/// What the graph holds and asks tract to compute while loading: finite weights and
/// constants, no control flow, and evaluation from constants within
/// [`crate::MAX_FOLDED_VALUES`] and [`crate::MAX_FOLDED_FMAS`].
pub(crate) fn check_constants(graph: &pb::GraphProto, file: &str) -> Result<(), PolicyError> {
    finite::check(graph).map_err(|(what, value)| PolicyError::NonFiniteConstant {
        file: file.to_owned(),
        what,
        value,
    })?;
    let unsupported = |reason| PolicyError::Unsupported {
        file: file.to_owned(),
        reason,
    };
    for (i, n) in graph.node.iter().enumerate() {
        if n.attribute
            .iter()
            .any(|a| a.g.is_some() || !a.graphs.is_empty())
        {
            return Err(unsupported(format!(
                "{} has a subgraph; control flow is not accepted in a policy",
                shown(i, n)
            )));
        }
    }
    folding::check(graph).map_err(|e| unsupported(e.to_string()))
}

/// Why the optimised model's cost cannot be bounded: a node whose size or count is not fixed.
#[derive(Debug, thiserror::Error)]
enum CostError {
    #[error("the shape {shape} of node `{node}` is not fixed")]
    Shape { node: String, shape: String },
    #[error("the cost {cost} of node `{node}` is not fixed")]
    Count { node: String, cost: String },
    /// Tract could not say (its error, with its causes).
    #[error("node `{node}`: {error}")]
    Tract { node: String, error: String },
}

/// Bytes of the optimised model's intermediate tensors, all of them at once (constants are
/// excluded: the file holds them); `Err` names a node whose shape is not fixed.
fn activation_bytes(model: &TypedModel) -> Result<usize, CostError> {
    let mut total = 0usize;
    for node in model.nodes() {
        for o in &node.outputs {
            if o.fact.konst.is_some() {
                continue;
            }
            let Some(shape) = o.fact.shape.as_concrete() else {
                return Err(CostError::Shape {
                    node: node.name.clone(),
                    shape: format!("{:?}", o.fact.shape),
                });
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
fn inference_fmas(model: &TypedModel) -> Result<f64, CostError> {
    let mut total = 0.0;
    for node in model.nodes() {
        let tract = |e: tract_onnx::prelude::TractError| CostError::Tract {
            node: node.name.clone(),
            error: format!("{e:#}"),
        };
        let inputs = model.node_input_facts(node.id).map_err(tract)?;
        let costs = node.op.cost(&inputs).map_err(tract)?;
        for (cost, n) in costs {
            if !cost.is_compute() {
                continue;
            }
            let n = n.to_i64().map_err(|_| CostError::Count {
                node: node.name.clone(),
                cost: n.to_string(),
            })?;
            total += n as f64;
        }
    }
    Ok(total)
}

/// The optimised model's intermediate tensors within [`MAX_ACTIVATION_BYTES`] and its
/// multiply-adds within what any CPU gets through in the budget.
pub(crate) fn check_optimised(
    model: &TypedModel,
    limits: &Limits,
    file: &str,
) -> Result<(), PolicyError> {
    let unsupported = |reason| PolicyError::Unsupported {
        file: file.to_owned(),
        reason,
    };
    let bytes = activation_bytes(model).map_err(|e| unsupported(e.to_string()))?;
    if bytes > MAX_ACTIVATION_BYTES {
        return Err(unsupported(format!(
            "one inference would hold {bytes} bytes of intermediate tensors, more \
             than the limit of {MAX_ACTIVATION_BYTES}"
        )));
    }
    let max_fmas = MAX_FMAS_PER_BUDGET_US
        * limits
            .max_inference_us
            .max(Limits::default().max_inference_us);
    let n = inference_fmas(model).map_err(|e| unsupported(e.to_string()))?;
    if n > max_fmas {
        return Err(unsupported(format!(
            "one inference needs {n:.3e} multiply-adds, more than any CPU does \
             within the budget of {} µs (at most {max_fmas:.3e})",
            max_fmas / MAX_FMAS_PER_BUDGET_US
        )));
    }
    Ok(())
}

/// The plan has one output, of shape `[1, 1]`.
pub(crate) fn check_plan_output(plan: &TypedSimplePlan, file: &str) -> Result<(), PolicyError> {
    let model = plan.model();
    let shape = model
        .output_fact(0)
        .ok()
        .and_then(|f| f.shape.as_concrete().map(|s| s.to_vec()));
    if model.outputs.len() != 1 || shape != Some(vec![1, 1]) {
        return Err(PolicyError::WrongOutput {
            file: file.to_owned(),
            found: model
                .output_fact(0)
                .map(|f| format!("{:?}", f.shape))
                .unwrap_or_default(),
        });
    }
    Ok(())
}

#[cfg(test)]
mod hostile_tests;
