//! Hand-built graphs for what the PyTorch exports do not reach: BatchNormalization folding,
//! shape-chain folding, errors that name the node, op and attribute, and the allocation guard.

use std::collections::HashMap;
use xalign_cli::onnx::{passes, Attr, Dim, Error, Graph, Node, ValueInfo};
use xalign_cli::reference;
use xalign_cli::tensor::{DType, Tensor};

fn node(name: &str, op: &str, inputs: &[&str], outputs: &[&str], attrs: Vec<(&str, Attr)>) -> Node {
    Node {
        name: name.into(),
        op: op.into(),
        domain: String::new(),
        inputs: inputs.iter().map(|s| s.to_string()).collect(),
        outputs: outputs.iter().map(|s| s.to_string()).collect(),
        attrs: attrs.into_iter().map(|(k, v)| (k.to_string(), v)).collect(),
    }
}

fn value(name: &str, shape: &[usize]) -> ValueInfo {
    ValueInfo {
        name: name.into(),
        dtype: Some(DType::F32),
        shape: Some(shape.iter().map(|&d| Dim::Fixed(d)).collect()),
    }
}

fn ramp(n: usize, scale: f32, offset: f32) -> Vec<f32> {
    (0..n)
        .map(|i| ((i * 37 % 17) as f32 - 8.0) * scale + offset)
        .collect()
}

fn conv_bn_graph() -> Graph {
    let mut init = HashMap::new();
    init.insert(
        "w".into(),
        Tensor::f32(vec![3, 2, 3, 3], ramp(54, 0.1, 0.0)),
    );
    init.insert("b".into(), Tensor::f32(vec![3], vec![0.1, -0.2, 0.3]));
    init.insert("gamma".into(), Tensor::f32(vec![3], vec![1.5, 0.5, -0.7]));
    init.insert("beta".into(), Tensor::f32(vec![3], vec![0.2, 0.0, -0.1]));
    init.insert("mean".into(), Tensor::f32(vec![3], vec![0.3, -0.1, 0.05]));
    init.insert("var".into(), Tensor::f32(vec![3], vec![0.9, 1.7, 0.2]));
    Graph {
        name: "conv_bn".into(),
        opset: 19,
        inputs: vec![value("x", &[1, 2, 5, 5])],
        outputs: vec![value("y", &[1, 3, 5, 5])],
        initializers: init,
        nodes: vec![
            node(
                "conv",
                "Conv",
                &["x", "w", "b"],
                &["c"],
                vec![("pads", Attr::Ints(vec![1, 1, 1, 1]))],
            ),
            node(
                "bn",
                "BatchNormalization",
                &["c", "gamma", "beta", "mean", "var"],
                &["y"],
                vec![("epsilon", Attr::Float(1e-3))],
            ),
        ],
    }
}

#[test]
fn batch_norm_folds_into_conv_without_changing_outputs() {
    let g = conv_bn_graph();
    let x = vec![(
        "x".to_string(),
        Tensor::f32(vec![1, 2, 5, 5], ramp(50, 0.3, 0.1)),
    )];
    let before = reference::run(&g, &x).unwrap();
    let mut f = g.clone();
    assert_eq!(passes::fold_batch_norm(&mut f), 1);
    assert_eq!(f.nodes.len(), 1);
    assert_eq!(f.nodes[0].op, "Conv");
    assert!(
        !f.initializers.contains_key("gamma"),
        "BN parameters are pruned"
    );
    let after = reference::run(&f, &x).unwrap();
    let (a, b) = (after[0].as_f32().unwrap(), before[0].as_f32().unwrap());
    for (p, q) in a.iter().zip(b) {
        assert!((p - q).abs() <= 1e-6 * q.abs().max(1.0), "{p} vs {q}");
    }
}

#[test]
fn batch_norm_is_not_folded_when_the_conv_output_has_other_readers() {
    let mut g = conv_bn_graph();
    g.outputs.push(value("c", &[1, 3, 5, 5]));
    assert_eq!(passes::fold_batch_norm(&mut g), 0);
    assert_eq!(g.nodes.len(), 2);
}

#[test]
fn shape_arithmetic_folds_to_a_constant_reshape() {
    // y = Reshape(x, Concat(Unsqueeze(Gather(Shape(x), 0)), [-1])): the dynamo exporter's way of
    // writing x.reshape(x.shape[0], -1).
    let mut init = HashMap::new();
    init.insert("zero".into(), Tensor::i64(vec![], vec![0]));
    init.insert("axes0".into(), Tensor::i64(vec![1], vec![0]));
    init.insert("minus1".into(), Tensor::i64(vec![1], vec![-1]));
    let g = Graph {
        name: "shape_chain".into(),
        opset: 19,
        inputs: vec![ValueInfo {
            name: "x".into(),
            dtype: Some(DType::F32),
            shape: Some(vec![
                Dim::Param("batch".into()),
                Dim::Fixed(3),
                Dim::Fixed(4),
            ]),
        }],
        outputs: vec![ValueInfo {
            name: "y".into(),
            dtype: Some(DType::F32),
            shape: None,
        }],
        initializers: init,
        nodes: vec![
            node("shape", "Shape", &["x"], &["s"], vec![]),
            node("gather", "Gather", &["s", "zero"], &["b"], vec![]),
            node("unsq", "Unsqueeze", &["b", "axes0"], &["b1"], vec![]),
            node(
                "cat",
                "Concat",
                &["b1", "minus1"],
                &["target"],
                vec![("axis", Attr::Int(0))],
            ),
            node("reshape", "Reshape", &["x", "target"], &["y"], vec![]),
        ],
    };
    let fixed: HashMap<String, Vec<usize>> = [("x".to_string(), vec![2, 3, 4])].into();
    let shapes = passes::infer_shapes(&g, &fixed).unwrap();
    assert_eq!(shapes["y"].shape, vec![2, 12]);
    assert_eq!(
        shapes["target"].constant,
        Some(Tensor::i64(vec![2], vec![2, -1]))
    );

    let mut f = g.clone();
    let report = passes::fold_constants(&mut f, &fixed).unwrap();
    assert_eq!(report.folded_nodes, 4);
    assert_eq!(f.nodes.len(), 1);
    assert_eq!(f.nodes[0].op, "Reshape");
    let x = vec![(
        "x".to_string(),
        Tensor::f32(vec![2, 3, 4], ramp(24, 1.0, 0.0)),
    )];
    assert_eq!(
        reference::run(&f, &x).unwrap(),
        reference::run(&g, &x).unwrap()
    );

    // Without the batch size the shape is not static, and inference says which input.
    match passes::infer_shapes(&g, &HashMap::new()) {
        Err(Error::Input { name, .. }) => assert_eq!(name, "x"),
        other => panic!("{other:?}"),
    }
}

#[test]
fn data_dependent_shapes_are_refused_by_inference() {
    let g = Graph {
        name: "dyn".into(),
        opset: 19,
        inputs: vec![
            value("x", &[2, 6]),
            ValueInfo {
                name: "target".into(),
                dtype: Some(DType::I64),
                shape: Some(vec![Dim::Fixed(2)]),
            },
        ],
        outputs: vec![value("y", &[3, 4])],
        initializers: HashMap::new(),
        nodes: vec![node("reshape", "Reshape", &["x", "target"], &["y"], vec![])],
    };
    let e = passes::infer_shapes(&g, &HashMap::new()).unwrap_err();
    assert!(
        e.to_string().contains("'reshape'") && e.to_string().contains("runtime data"),
        "{e}"
    );
}

#[test]
fn errors_name_the_node_the_op_and_the_attribute() {
    let mut g = conv_bn_graph();
    g.nodes[0]
        .attrs
        .push(("kernel_sahpe".into(), Attr::Ints(vec![3, 3])));
    let x = vec![(
        "x".to_string(),
        Tensor::f32(vec![1, 2, 5, 5], vec![0.0; 50]),
    )];
    match reference::run(&g, &x) {
        Err(e @ Error::UnsupportedAttribute { .. }) => {
            let s = e.to_string();
            assert!(
                s.contains("'conv'") && s.contains("Conv") && s.contains("kernel_sahpe"),
                "{s}"
            );
        }
        other => panic!("{other:?}"),
    }
    let mut g = conv_bn_graph();
    g.nodes[1].op = "NonMaxSuppression".into();
    match reference::run(&g, &x) {
        Err(e @ Error::UnsupportedOp { .. }) => {
            assert!(e.to_string().contains("'bn'") && e.to_string().contains("NonMaxSuppression"));
            assert!(e.is_unsupported());
        }
        other => panic!("{other:?}"),
    }
    let mut g = conv_bn_graph();
    g.nodes[0].attrs[0].1 = Attr::Ints(vec![1, 1, -1, 1]);
    match reference::run(&g, &x) {
        Err(Error::InvalidAttribute { node, attr, .. }) => {
            assert_eq!((node.as_str(), attr.as_str()), ("conv", "pads"))
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn wrong_inputs_are_named() {
    let g = conv_bn_graph();
    let wrong_shape = vec![(
        "x".to_string(),
        Tensor::f32(vec![1, 2, 5, 4], vec![0.0; 40]),
    )];
    assert!(
        matches!(reference::run(&g, &wrong_shape), Err(Error::Input { name, .. }) if name == "x")
    );
    let misspelt = vec![(
        "X".to_string(),
        Tensor::f32(vec![1, 2, 5, 5], vec![0.0; 50]),
    )];
    assert!(matches!(
        reference::run(&g, &misspelt),
        Err(Error::Input { .. })
    ));
    assert!(matches!(reference::run(&g, &[]), Err(Error::Input { name, .. }) if name == "x"));
}

#[test]
fn values_that_ask_for_huge_outputs_are_refused_not_allocated() {
    let mut init = HashMap::new();
    init.insert(
        "shape".into(),
        Tensor::i64(vec![3], vec![1 << 20, 1 << 20, 1 << 20]),
    );
    let g = Graph {
        name: "huge".into(),
        opset: 19,
        inputs: vec![],
        outputs: vec![value("y", &[])],
        initializers: init,
        nodes: vec![node("cos", "ConstantOfShape", &["shape"], &["y"], vec![])],
    };
    let e = reference::run(&g, &[]).unwrap_err();
    assert!(e.to_string().contains("exceeds"), "{e}");
}

/// A conv whose padding asks for a huge output from a one-pixel input is refused before its
/// tap tables (16 bytes per tap and output position) or outputs are allocated: the fuzzer's
/// out-of-memory case (a 3×3 kernel over 2^13 × 2^13 outputs, 9·2^26 taps) and the output
/// bound itself (2^15 × 2^15 positions).
#[test]
fn a_conv_padded_into_a_huge_output_is_refused_not_allocated() {
    for pad in [(1i64 << 12) + 1, 1 << 14] {
        let mut init = HashMap::new();
        init.insert("w".into(), Tensor::f32(vec![1, 1, 3, 3], vec![0.5; 9]));
        let g = Graph {
            name: "huge-conv".into(),
            opset: 19,
            inputs: vec![value("x", &[1, 1, 1, 1])],
            outputs: vec![value("y", &[])],
            initializers: init,
            nodes: vec![node(
                "c",
                "Conv",
                &["x", "w"],
                &["y"],
                vec![("pads", Attr::Ints(vec![pad, pad, pad, pad]))],
            )],
        };
        let x = vec![("x".to_string(), Tensor::f32(vec![1, 1, 1, 1], vec![1.0]))];
        let e = reference::run(&g, &x).unwrap_err();
        assert!(e.to_string().contains("exceeds"), "pad {pad}: {e}");
    }
}
