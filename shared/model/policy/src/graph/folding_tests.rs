use super::*;
use crate::testing::*;
use crate::{Limits, Policy};

/// The shape of a Stable-Baselines3 SAC actor as torch's TorchScript exporter writes it
/// (`Shape → ConstantOfShape → Add` for `ones_like(mean) * std`, `Shape → Expand` for
/// `broadcast_tensors`), with a 25-4-1 network and a log-std head.
fn sb3_like() -> pb::GraphProto {
    let w = |name: &str, rows: i64, cols: i64, scale: f32| {
        let v: Vec<f32> = (0..rows * cols)
            .map(|i| ((i * 7919 % 23) as f32 / 23.0 - 0.5) * scale)
            .collect();
        floats(name, &[rows, cols], &v)
    };
    let gemm =
        |x: &str, w: &str, b: &str, y: &str| with_int(node("Gemm", &[x, w, b], &[y]), "transB", 1);
    let nodes = vec![
        with_int(node("Cast", &["errors"], &["cast"]), "to", 1),
        with_int(node("Flatten", &["cast"], &["flat"]), "axis", 1),
        gemm("flat", "w0", "b0", "h0"),
        node("Relu", &["h0"], &["r0"]),
        gemm("r0", "wmu", "bmu", "mu"),
        gemm("r0", "wls", "bls", "ls"),
        constant("lo", floats("", &[], &[-20.0])),
        constant("hi", floats("", &[], &[2.0])),
        node("Clip", &["ls", "lo", "hi"], &["clipped"]),
        node("Exp", &["clipped"], &["std0"]),
        constant("one", floats("", &[], &[1.0])),
        node("Mul", &["one", "std0"], &["std"]),
        node("Shape", &["mu"], &["s0"]),
        with_tensor(
            node("ConstantOfShape", &["s0"], &["zeros"]),
            "value",
            floats("", &[1], &[0.0]),
        ),
        node("Add", &["zeros", "mu"], &["loc"]),
        node("Add", &["loc", "std"], &["both"]),
        node("Shape", &["both"], &["s1"]),
        node("Expand", &["mu", "s1"], &["mean"]),
        node("Tanh", &["mean"], &["action"]),
    ];
    let inits = vec![
        w("w0", 4, 25, 0.8),
        floats("b0", &[4], &[0.1, -0.1, 0.05, 0.0]),
        w("wmu", 1, 4, 1.5),
        floats("bmu", &[1], &[0.2]),
        w("wls", 1, 4, 1.0),
        floats("bls", &[1], &[-1.0]),
    ];
    graph_to(nodes, inits, "action", &[1, 1])
}

#[test]
fn an_sb3_actor_export_folds_only_small_tensors_and_loads() {
    let g = sb3_like();
    check(&g).unwrap();
    // Node order does not matter to the bound.
    let mut reversed = g.clone();
    reversed.node.reverse();
    check(&reversed).unwrap();
    // Through the loader: the same gains as the network without the broadcasting nodes.
    let mut p = Policy::load_bytes(
        &model(g.clone(), Some("squashed-action")),
        "sb3.onnx",
        &Limits::default(),
    )
    .unwrap();
    let mut plain = g;
    plain
        .node
        .retain(|n| !["Shape", "ConstantOfShape", "Add", "Expand"].contains(&n.op_type.as_str()));
    plain.node.last_mut().unwrap().input[0] = "mu".into();
    let mut q = Policy::load_bytes(
        &model(plain, Some("squashed-action")),
        "plain.onnx",
        &Limits::default(),
    )
    .unwrap();
    for (name, h) in crate::probes() {
        let (a, b) = (p.gain(&h).unwrap(), q.gain(&h).unwrap());
        assert_eq!(a.to_bits(), b.to_bits(), "{name}: {a} vs {b}");
    }
}

#[test]
fn shapes_computed_from_the_input_shape_are_followed() {
    // torch's dynamic reshape: Shape → Gather → Unsqueeze → Concat with −1 → Reshape.
    let nodes = vec![
        node("Shape", &["errors"], &["s"]),
        constant("zero", ints("", &[], &[0])),
        with_int(node("Gather", &["s", "zero"], &["batch"]), "axis", 0),
        constant("axes", ints("", &[1], &[0])),
        node("Unsqueeze", &["batch", "axes"], &["b1"]),
        constant("minus1", ints("", &[1], &[-1])),
        with_int(node("Concat", &["b1", "minus1"], &["target"]), "axis", 0),
        node("Reshape", &["errors", "target"], &["x"]),
        // A folded ConstantOfShape of the same target: [1, −1] is not a shape, refused…
    ];
    let mut g = graph([nodes.clone(), mean_to_kappa("x")].concat(), vec![]);
    check(&g).unwrap();
    Policy::load_bytes(&model(g.clone(), None), "dyn.onnx", &Limits::default()).unwrap();
    // …while the Shape → Gather → Unsqueeze values are known exactly: [1] → a [1] tensor.
    g.node.push(node("ConstantOfShape", &["b1"], &["c"]));
    check(&g).unwrap();
    g.node.push(node("ConstantOfShape", &["target"], &["bad"]));
    let e = check(&g).unwrap_err().to_string();
    assert!(
        e.contains("`ConstantOfShape`") && e.contains("cannot be worked out"),
        "{e}"
    );
}

fn refused(nodes: Vec<pb::NodeProto>, inits: Vec<pb::TensorProto>) -> String {
    let mut all = nodes;
    all.extend(mean_to_kappa("errors"));
    check(&graph(all, inits)).unwrap_err().to_string()
}

#[test]
fn what_tract_would_fold_is_bounded_before_it_does() {
    let big = || constant("shape", ints("", &[2], &[40000, 40000]));
    let e = refused(
        vec![big(), node("ConstantOfShape", &["shape"], &["c"])],
        vec![],
    );
    assert!(
        e.contains("`ConstantOfShape`")
            && e.contains("[40000, 40000]")
            && e.contains("only from constants"),
        "{e}"
    );
    let e = refused(
        vec![
            big(),
            constant("x", floats("", &[], &[1.0])),
            node("Expand", &["x", "shape"], &["c"]),
        ],
        vec![],
    );
    assert!(
        e.contains("`Expand`") && e.contains("1600000000 values"),
        "{e}"
    );
    let e = refused(
        vec![
            big(),
            constant("x", floats("", &[1, 1], &[1.0])),
            node("Tile", &["x", "shape"], &["c"]),
        ],
        vec![],
    );
    assert!(e.contains("`Tile`"), "{e}");
    let e = refused(
        vec![
            constant("a", ints("", &[], &[0])),
            constant("b", ints("", &[], &[1 << 40])),
            constant("d", ints("", &[], &[1])),
            node("Range", &["a", "b", "d"], &["r"]),
        ],
        vec![],
    );
    assert!(
        e.contains("`Range`") && e.contains("1099511627776 values"),
        "{e}"
    );
    // Many small folds add up.
    let mut nodes = vec![constant("shape", ints("", &[2], &[1000, 100]))];
    for i in 0..11 {
        nodes.push(node("ConstantOfShape", &["shape"], &[&format!("c{i}")]));
    }
    let e = refused(nodes, vec![]);
    assert!(
        e.contains("node 11 (`ConstantOfShape`)")
            && e.contains("with the 1000000 values folded before it"),
        "{e}"
    );
    // The input's shape doubled by Concat: the values stop being tracked, the sizes do not.
    let mut nodes = vec![node("Shape", &["errors"], &["s0"])];
    for i in 0..30 {
        let (a, b) = (format!("s{i}"), format!("s{}", i + 1));
        nodes.push(with_int(node("Concat", &[&a, &a], &[&b]), "axis", 0));
    }
    let e = refused(nodes, vec![]);
    assert!(
        e.contains("`Concat`") && e.contains("only from constants"),
        "{e}"
    );
}

#[test]
fn folded_multiply_adds_are_bounded() {
    let c = |name: &str, dims: &[i64]| {
        vec![
            constant(
                &format!("{name}_shape"),
                ints("", &[dims.len() as i64], dims),
            ),
            with_tensor(
                node("ConstantOfShape", &[&format!("{name}_shape")], &[name]),
                "value",
                floats("", &[1], &[1.0]),
            ),
        ]
    };
    let mut nodes = [c("a", &[512, 512]), c("b", &[512, 512])].concat();
    nodes.push(node("MatMul", &["a", "b"], &["ab"]));
    let e = refused(nodes, vec![]);
    assert!(
        e.contains("`MatMul`") && e.contains("134217728 multiply-adds"),
        "{e}"
    );
    // A small one folds.
    let mut nodes = [c("a", &[8, 8]), c("b", &[8, 8])].concat();
    nodes.push(node("MatMul", &["a", "b"], &["ab"]));
    nodes.extend(mean_to_kappa("errors"));
    check(&graph(nodes, vec![])).unwrap();
}

#[test]
fn a_fold_of_unknown_size_is_refused_and_a_shape_of_unknown_rank_is_not() {
    // `TopK`'s output shape is not modelled: the `Shape` of it is a constant of unknown
    // value. Reshaping a runtime tensor by it runs at inference…
    let nodes = vec![
        constant("k", ints("", &[1], &[5])),
        node("TopK", &["errors", "k"], &["top", "idx"]),
        node("Shape", &["top"], &["s"]),
        node("Reshape", &["top", "s"], &["same"]),
    ];
    check(&graph(
        [nodes.clone(), mean_to_kappa("same")].concat(),
        vec![],
    ))
    .unwrap();
    // …a ConstantOfShape of it would be evaluated while loading, at a size not known.
    let mut more = nodes;
    more.push(node("ConstantOfShape", &["s"], &["c"]));
    let e = refused(more, vec![]);
    assert!(
        e.contains("`ConstantOfShape`") && e.contains("cannot be worked out"),
        "{e}"
    );
    // An operator not modelled, computed from constants.
    let e = refused(
        vec![
            constant("x", floats("", &[2], &[1.0, 2.0])),
            node("NonZero", &["x"], &["nz"]),
        ],
        vec![],
    );
    assert!(
        e.contains("`NonZero`") && e.contains("not worked out beforehand"),
        "{e}"
    );
    // A node without inputs other than `Constant` counts as computed from constants.
    let e = refused(
        vec![with_ints(node("RandomNormal", &[], &["r"]), "shape", &[4])],
        vec![],
    );
    assert!(e.contains("`RandomNormal`"), "{e}");
}

#[test]
fn a_tensor_written_twice_is_refused() {
    let nodes = vec![
        node("Relu", &["errors"], &["x"]),
        node("Neg", &["errors"], &["x"]),
    ];
    let e = check(&graph([nodes, mean_to_kappa("x")].concat(), vec![]))
        .unwrap_err()
        .to_string();
    assert!(e.contains("node 1 (`Neg`) writes `x`"), "{e}");
    let nodes = vec![node("Relu", &["errors"], &["errors"])];
    let e = check(&graph([nodes, mean_to_kappa("errors")].concat(), vec![]))
        .unwrap_err()
        .to_string();
    assert!(e.contains("writes `errors`"), "{e}");
}

#[test]
fn shapes_follow_the_onnx_definitions() {
    use super::shapes::{broadcast, matmul_shape};
    assert_eq!(broadcast(&[&[1, 3], &[4, 1]]), Some(vec![4, 3]));
    assert_eq!(broadcast(&[&[2, 3], &[3]]), Some(vec![2, 3]));
    assert_eq!(broadcast(&[&[0, 1], &[1, 5]]), Some(vec![0, 5]));
    assert_eq!(broadcast(&[&[2, 3], &[4]]), None);
    assert_eq!(matmul_shape(&[1, 25], &[25, 32]), Some(vec![1, 32]));
    assert_eq!(matmul_shape(&[25], &[25, 32]), Some(vec![32]));
    assert_eq!(
        matmul_shape(&[3, 1, 4, 5], &[2, 5, 6]),
        Some(vec![3, 2, 4, 6])
    );
    assert_eq!(matmul_shape(&[4], &[4]), Some(vec![]));
    assert_eq!(matmul_shape(&[1, 24], &[25, 1]), None);
}

/// The shape the pass works out for `out` of a graph of `nodes` from `errors`.
fn folds_to(nodes: Vec<pb::NodeProto>, out: &str) -> Option<Vec<u64>> {
    let g = graph(nodes, vec![]);
    let mut facts = given_facts(&g);
    let unknown = Fact::default();
    for i in order(&g).unwrap() {
        let n = &g.node[i];
        let ins: Vec<Option<&Fact>> = n
            .input
            .iter()
            .map(|x| (!x.is_empty()).then(|| facts.get(x.as_str()).unwrap_or(&unknown)))
            .collect();
        let constant = evaluation(n, &ins) != Evaluation::Runtime;
        let outs = shapes::infer(&Node { n, ins: &ins }, constant);
        for (name, f) in n.output.iter().zip(outs) {
            facts.insert(name.as_str(), f);
        }
    }
    facts.get(out)?.shape.as_deref().map(<[u64]>::to_vec)
}

fn int_constant(name: &str, v: &[i64]) -> pb::NodeProto {
    constant(name, ints("", &[v.len() as i64], v))
}

/// Node rules through the whole pass (a wrong size would trip the bound or be unknown).
#[test]
fn slices_and_reshapes_follow_the_onnx_definitions() {
    let c = int_constant;
    let slice = |s: &[i64], e: &[i64], a: &[i64], st: &[i64]| {
        folds_to(
            vec![
                c("st", s),
                c("en", e),
                c("ax", a),
                c("sp", st),
                node("Slice", &["errors", "st", "en", "ax", "sp"], &["y"]),
            ],
            "y",
        )
    };
    assert_eq!(slice(&[0], &[i64::MAX], &[1], &[1]), Some(vec![1, 25]));
    assert_eq!(slice(&[-5], &[100], &[1], &[2]), Some(vec![1, 3]));
    assert_eq!(slice(&[24], &[0], &[-1], &[-3]), Some(vec![1, 8]));
    assert_eq!(slice(&[-1], &[i64::MIN], &[1], &[-1]), Some(vec![1, 25]));
    let reshape = |t: &[i64]| {
        folds_to(
            vec![c("t", t), node("Reshape", &["errors", "t"], &["y"])],
            "y",
        )
    };
    assert_eq!(reshape(&[5, -1]), Some(vec![5, 5]));
    assert_eq!(reshape(&[0, 5, 5]), Some(vec![1, 5, 5]));
    assert_eq!(reshape(&[4, -1]), None);
    assert_eq!(reshape(&[-1, -1]), None);
}

#[test]
fn axes_repeats_and_ranges_follow_the_onnx_definitions() {
    let c = int_constant;
    let with_axis = |op: &str, axes: &[i64]| {
        folds_to(vec![c("a", axes), node(op, &["errors", "a"], &["y"])], "y")
    };
    assert_eq!(with_axis("Unsqueeze", &[0, -1]), Some(vec![1, 1, 25, 1]));
    assert_eq!(with_axis("Squeeze", &[0]), Some(vec![25]));
    assert_eq!(with_axis("Squeeze", &[1]), None);
    assert_eq!(with_axis("ReduceSum", &[-1]), Some(vec![1, 1]));
    assert_eq!(with_axis("Tile", &[3, 2]), Some(vec![3, 50]));
    assert_eq!(with_axis("Expand", &[4, 1, 1]), Some(vec![4, 1, 25]));
    assert_eq!(with_axis("Expand", &[2]), None);
    let t = folds_to(
        vec![with_ints(
            node("Transpose", &["errors"], &["y"]),
            "perm",
            &[1, 0],
        )],
        "y",
    );
    assert_eq!(t, Some(vec![25, 1]));
    let s = folds_to(
        vec![
            with_int(
                with_int(node("Shape", &["errors"], &["s"]), "start", -1),
                "end",
                5,
            ),
            node("ConstantOfShape", &["s"], &["y"]),
        ],
        "y",
    );
    assert_eq!(s, Some(vec![25]));
    let r = |a: f32, b: f32, d: f32| {
        folds_to(
            vec![
                constant("a", floats("", &[], &[a])),
                constant("b", floats("", &[], &[b])),
                constant("d", floats("", &[], &[d])),
                node("Range", &["a", "b", "d"], &["y"]),
            ],
            "y",
        )
    };
    assert_eq!(r(0.0, 10.0, 3.0), Some(vec![4]));
    assert_eq!(r(10.0, 0.0, 1.0), Some(vec![0]));
    assert_eq!(r(0.0, 1.0, 0.0), None);
}
