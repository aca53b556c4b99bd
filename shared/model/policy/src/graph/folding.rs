//! The bound on what tract evaluates while loading.
//!
//! Tract's analysis and optimiser evaluate every node whose inputs are all known (weights,
//! `Constant`s, the `Shape` of a tensor whose shape is fixed, and what is computed from
//! those), whatever the size of the result: a `ConstantOfShape` of [40000, 40000], or the
//! sum of a [40000, 1] and a [1, 40000] initializer, is 6.4 GB from a small file, and
//! tract only compares the result with its own budget after allocating it. So before
//! tract sees the graph, each node it would evaluate has its output shapes worked out
//! ([`super::shapes`]) from the shapes and small values of its inputs (a `ConstantOfShape`'s
//! shape input, an `Expand`'s target, `Tile` repeats, `Range` bounds), and the sum of their
//! sizes is held to [`MAX_FOLDED_VALUES`], the multiply-adds of constant `MatMul`s and
//! `Gemm`s to [`MAX_FOLDED_FMAS`]. A node evaluated from constants whose output size cannot
//! be worked out beforehand (an operator not modelled, an input of unknown shape) is
//! refused. Nodes that read the model's input run at inference, where the optimised
//! model's bounds apply.
//!
//! Exports of SB3 actors with torch's TorchScript exporter hold such nodes on purpose
//! (`Shape → ConstantOfShape` for `ones_like`, `Shape → Expand` for `broadcast_tensors`):
//! with the static `[1, 25]` input they evaluate a `[1, 1]` tensor each.

use super::fact::{self, DType, Fact, Node, volume};
use super::{shapes, shown, values};
use crate::{INPUT_LEN, MAX_FOLDED_FMAS, MAX_FOLDED_VALUES};
use std::collections::{HashMap, HashSet, VecDeque};
use std::rc::Rc;
use tract_onnx::pb;

/// Why a graph is refused before tract sees it.
#[derive(Debug, thiserror::Error)]
pub(super) enum FoldError {
    #[error(
        "{node} writes `{output}`, which is already a graph input, an initializer or another \
         node's output"
    )]
    Rewrites { node: String, output: String },
    #[error("{node} computes only from constants, which tract would evaluate while loading; {why}")]
    Folded { node: String, why: FoldRefusal },
}

/// Why a node evaluated from constants is refused.
#[derive(Debug, thiserror::Error)]
pub(super) enum FoldRefusal {
    #[error(
        "the size of what `{0}` computes is not worked out beforehand, so it is refused (an \
         export with constant folding, torch.onnx.export's default, leaves its result in the \
         file instead)"
    )]
    NotModelled(String),
    #[error(
        "its output's size cannot be worked out beforehand (an input's shape or values are not \
         known), so it is refused"
    )]
    UnknownSize,
    #[error(
        "it makes a tensor of shape {shape:?} ({size} values),{} more than the limit of \
         {MAX_FOLDED_VALUES} values",
        if *.before == 0 { String::new() } else { format!(" with the {before} values folded before it,") }
    )]
    Values {
        shape: Vec<u64>,
        size: u64,
        before: u64,
    },
    #[error(
        "its {0} multiply-adds, with those of the nodes before it, exceed the limit of \
         {MAX_FOLDED_FMAS}"
    )]
    Fmas(u64),
}

/// How tract treats a node while loading.
#[derive(Debug, PartialEq)]
enum Evaluation {
    /// Runs at inference (it reads the model's input).
    Runtime,
    /// Its value is in the file (`Constant`) or is its input's (`Identity`).
    Free,
    /// Evaluated while loading, from constants or from its input's shape.
    Folded,
}

fn evaluation(n: &pb::NodeProto, ins: &[Option<&Fact>]) -> Evaluation {
    let all_constant = ins.iter().flatten().all(|f| f.constant);
    match n.op_type.as_str() {
        // A dense `Constant` is data from the file; a sparse one tract would densify.
        "Constant" if n.attribute.iter().all(|a| a.sparse_tensor.is_none()) => Evaluation::Free,
        // Known from the input's shape alone.
        "Shape" | "Size" | "EyeLike" | "ConstantLike" => Evaluation::Folded,
        // Tract hands the same tensor on.
        "Identity" if all_constant => Evaluation::Free,
        _ if all_constant => Evaluation::Folded,
        _ => Evaluation::Runtime,
    }
}

/// The nodes in an order where each comes after the producers of its inputs (Kahn's
/// algorithm, file order among the ready ones); a node on a cycle comes when nothing else
/// is ready, its unproduced inputs unknown. Linear in the graph's size.
fn order(graph: &pb::GraphProto) -> Result<Vec<usize>, FoldError> {
    let mut producer: HashMap<&str, usize> = HashMap::new();
    let given: HashSet<&str> = graph
        .initializer
        .iter()
        .map(|t| t.name.as_str())
        .chain(graph.input.iter().map(|i| i.name.as_str()))
        .collect();
    for (i, n) in graph.node.iter().enumerate() {
        for o in n.output.iter().filter(|o| !o.is_empty()) {
            if given.contains(o.as_str()) || producer.insert(o, i).is_some() {
                return Err(FoldError::Rewrites {
                    node: shown(i, n),
                    output: o.clone(),
                });
            }
        }
    }
    let mut waiting = vec![0usize; graph.node.len()];
    let mut consumers: Vec<Vec<usize>> = vec![Vec::new(); graph.node.len()];
    for (i, n) in graph.node.iter().enumerate() {
        for p in n.input.iter().filter_map(|x| producer.get(x.as_str())) {
            waiting[i] += 1;
            consumers[*p].push(i);
        }
    }
    let mut ready: VecDeque<usize> = (0..graph.node.len()).filter(|&i| waiting[i] == 0).collect();
    let mut done = vec![false; graph.node.len()];
    let mut out = Vec::with_capacity(graph.node.len());
    let mut next_stuck = 0;
    while out.len() < graph.node.len() {
        let i = match ready.pop_front() {
            Some(i) if !done[i] => i,
            Some(_) => continue,
            None => {
                while done[next_stuck] {
                    next_stuck += 1;
                }
                next_stuck
            }
        };
        done[i] = true;
        out.push(i);
        for &c in &consumers[i] {
            waiting[c] -= 1;
            if waiting[c] == 0 && !done[c] {
                ready.push_back(c);
            }
        }
    }
    Ok(out)
}

/// The facts of the graph's initializers and inputs: initializers are constants with their
/// declared shapes (and values when small); the model's input is `[1, 25]` f32, as the
/// loader declares it to tract.
fn given_facts(graph: &pb::GraphProto) -> HashMap<&str, Fact> {
    let mut facts = HashMap::new();
    for i in &graph.input {
        facts.insert(
            i.name.as_str(),
            Fact {
                constant: false,
                dtype: Some(DType::Float),
                shape: Some(Rc::from([1, INPUT_LEN as u64].as_slice())),
                values: None,
            },
        );
    }
    let dims = |d: &[i64]| -> Option<fact::Dims> {
        let d: Vec<u64> = d
            .iter()
            .map(|&x| u64::try_from(x).ok())
            .collect::<Option<_>>()?;
        (d.len() <= fact::MAX_RANK).then(|| d.into())
    };
    for t in &graph.initializer {
        facts.insert(
            t.name.as_str(),
            Fact {
                constant: true,
                dtype: DType::try_from(t.data_type).ok(),
                shape: dims(&t.dims),
                values: values::tensor_values(t).map(Into::into),
            },
        );
    }
    for s in &graph.sparse_initializer {
        if let Some(v) = &s.values {
            facts.insert(
                v.name.as_str(),
                Fact {
                    constant: true,
                    dtype: DType::try_from(v.data_type).ok(),
                    shape: dims(&s.dims),
                    values: None,
                },
            );
        }
    }
    facts
}

/// What folding has cost so far.
#[derive(Default)]
struct Budget {
    values: u64,
    fmas: u64,
}

impl Budget {
    /// Charges a folded node's outputs (and multiply-adds), or says why it is refused.
    fn charge(&mut self, i: usize, node: &Node, outs: &[Fact]) -> Result<(), FoldError> {
        let n = node.n;
        let refuse = |why: FoldRefusal| {
            Err(FoldError::Folded {
                node: shown(i, n),
                why,
            })
        };
        if !shapes::known_op(&n.op_type) {
            return refuse(FoldRefusal::NotModelled(n.op_type.clone()));
        }
        if n.op_type == "Shape" && outs.iter().all(|o| o.shape.is_none()) {
            // The rank of a tensor tract holds anyway; only a fold of it needs its value.
            return Ok(());
        }
        for o in outs {
            let Some(shape) = o.shape.as_deref() else {
                return refuse(FoldRefusal::UnknownSize);
            };
            let size = volume(shape).unwrap_or(u64::MAX);
            let before = self.values;
            self.values = self.values.saturating_add(size);
            if self.values > MAX_FOLDED_VALUES {
                return refuse(FoldRefusal::Values {
                    shape: shape.to_vec(),
                    size,
                    before,
                });
            }
        }
        let fmas = match n.op_type.as_str() {
            "MatMul" | "Gemm" => {
                let k = match (n.op_type.as_str(), node.shape(0)) {
                    ("Gemm", Some([k, _]))
                        if n.attribute.iter().any(|a| a.name == "transA" && a.i != 0) =>
                    {
                        *k
                    }
                    (_, Some(a)) => a.last().copied().unwrap_or(1),
                    (_, None) => u64::MAX,
                };
                outs.first()
                    .and_then(|o| volume(o.shape.as_deref()?))
                    .and_then(|v| v.checked_mul(k))
                    .unwrap_or(u64::MAX)
            }
            _ => 0,
        };
        self.fmas = self.fmas.saturating_add(fmas);
        if self.fmas > MAX_FOLDED_FMAS {
            return refuse(FoldRefusal::Fmas(fmas));
        }
        Ok(())
    }
}

/// Refuses a graph that would make tract evaluate, while loading, more than the bounds
/// allow, or something whose size is not known beforehand; `Err` names the node.
pub(super) fn check(graph: &pb::GraphProto) -> Result<(), FoldError> {
    let mut facts = given_facts(graph);
    let unknown = Fact::default();
    let mut budget = Budget::default();
    for i in order(graph)? {
        let n = &graph.node[i];
        let ins: Vec<Option<&Fact>> = n
            .input
            .iter()
            .map(|x| (!x.is_empty()).then(|| facts.get(x.as_str()).unwrap_or(&unknown)))
            .collect();
        let node = Node { n, ins: &ins };
        let evaluation = evaluation(n, &ins);
        let outs = shapes::infer(&node, evaluation != Evaluation::Runtime);
        if evaluation == Evaluation::Folded {
            budget.charge(i, &node, &outs)?;
        }
        drop(ins);
        for (name, fact) in n.output.iter().zip(outs) {
            facts.insert(name.as_str(), fact);
        }
    }
    Ok(())
}

#[cfg(test)]
#[path = "folding_tests.rs"]
mod tests;
