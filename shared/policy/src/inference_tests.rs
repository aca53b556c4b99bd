use super::*;
use crate::writer::{Head, seeded_mlp};
use crate::{decode, encode, policy_id};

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
    let mut nan = decode(&single).unwrap();
    let g = nan.graph.as_mut().unwrap();
    g.node.truncate(1);
    g.node[0].output[0] = "kappa".into();
    g.initializer
        .iter_mut()
        .find(|t| t.name == "b0")
        .unwrap()
        .float_data[0] = f32::NAN;
    let e = Policy::load_bytes(&encode(&nan), name, &l).unwrap_err();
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

#[test]
fn one_input_tensor_serves_every_inference_and_gains_are_bit_identical() {
    let bytes = seeded_mlp(&[25, 32, 32, 32, 1], 9, Head::Kappa)
        .to_onnx()
        .unwrap();
    let mut p = Policy::load_bytes(&bytes, "reuse.onnx", &Limits::default()).unwrap();
    let tensor = Arc::as_ptr(&p.input);
    let plan = p.state.plan().clone();
    // Twice over the probes, so each history follows a different one.
    for (name, h) in probes().into_iter().chain(probes().into_iter().rev()) {
        let k = p.gain(&h).unwrap();
        // What a fresh tensor per run (the loader before) gives.
        let fresh = plan
            .run(tvec!(
                Tensor::from_shape(&[1, INPUT_LEN], &h)
                    .unwrap()
                    .into_tvalue()
            ))
            .unwrap();
        let want = *fresh[0]
            .to_plain_array_view::<f32>()
            .unwrap()
            .iter()
            .next()
            .unwrap();
        assert_eq!(k.to_bits(), want.to_bits(), "{name}: {k} vs {want}");
        assert_eq!(Arc::as_ptr(&p.input), tensor, "{name}: a new input tensor");
        assert_eq!(Arc::strong_count(&p.input), 1);
    }
}
