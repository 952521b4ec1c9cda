//! Every op on random inputs — any rank from 0 to 4, dims 0 to 3, float, integer and bool
//! tensors, random values for the common attributes — must return a value or an error, never
//! panic. This is the host's share of the bad-input policy: a hostile model reaches these ops
//! with exactly such inputs.

use xalign_cli::onnx::{Attr, Node};
use xalign_cli::reference::ops::{self, SUPPORTED_OPS};
use xalign_cli::tensor::{Data, Tensor};

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
}

fn tensor(rng: &mut Rng) -> Tensor {
    let rank = rng.below(5) as usize;
    let shape: Vec<usize> = (0..rank).map(|_| rng.below(4) as usize).collect();
    let n: usize = shape.iter().product();
    let vals: Vec<f64> = (0..n).map(|_| rng.below(9) as f64 - 4.0).collect();
    let data = match rng.below(4) {
        0 | 1 => Data::from_f64(xalign_cli::tensor::DType::F32, &vals),
        2 => Data::I64(vals.iter().map(|&v| v as i64).collect()),
        _ => Data::Bool(vals.iter().map(|&v| v > 0.0).collect()),
    };
    Tensor { shape, data }
}

/// Whether `op` takes attribute `name` (probed: an op names an attribute it does not implement).
fn accepts(op: &str, name: &str, value: &Attr) -> bool {
    let node = Node {
        name: "probe".into(),
        op: op.into(),
        domain: String::new(),
        inputs: vec![],
        outputs: vec!["y".into()],
        attrs: vec![(name.into(), value.clone())],
    };
    !matches!(ops::run(&node, 19, &[]),
        Err(xalign_cli::onnx::Error::UnsupportedAttribute { attr, detail, .. })
            if attr == name && detail.starts_with("not implemented for this op"))
}

fn attrs(rng: &mut Rng) -> Vec<(String, Attr)> {
    let mut a = Vec::new();
    let ints = |rng: &mut Rng| {
        (0..rng.below(5))
            .map(|_| rng.below(7) as i64 - 3)
            .collect::<Vec<_>>()
    };
    for name in [
        "axis",
        "axes",
        "perm",
        "kernel_shape",
        "pads",
        "strides",
        "dilations",
        "group",
        "keepdims",
        "blocksize",
        "batch_dims",
        "num_outputs",
        "k",
        "upper",
        "to",
        "fmod",
        "transA",
        "transB",
        "ceil_mode",
        "count_include_pad",
        "num_groups",
        "offset_group",
        "output_padding",
        "output_shape",
        "split",
        "largest",
        "sorted",
        "exclusive",
        "reverse",
        "p",
    ] {
        match rng.below(4) {
            0 => a.push((name.to_string(), Attr::Int(rng.below(9) as i64 - 4))),
            1 => a.push((name.to_string(), Attr::Ints(ints(rng)))),
            _ => {}
        }
    }
    if rng.below(3) == 0 {
        let eq = [
            "ij,jk->ik",
            "ii->i",
            "...i,...i",
            "i,j",
            "ab",
            "->",
            "a...a->",
        ];
        a.push((
            "equation".into(),
            Attr::String(eq[rng.below(eq.len() as u64) as usize].into()),
        ));
    }
    if rng.below(3) == 0 {
        let modes = [
            "nearest", "linear", "bilinear", "constant", "reflect", "edge", "DCR", "CRD",
        ];
        a.push((
            "mode".into(),
            Attr::String(modes[rng.below(modes.len() as u64) as usize].into()),
        ));
    }
    a
}

#[test]
fn no_op_panics_on_random_inputs() {
    let mut rng = Rng(0x2545_F491_4F6C_DD1D);
    std::panic::set_hook(Box::new(|_| {}));
    let mut panics: Vec<String> = Vec::new();
    let mut ran = 0usize;
    let mut ok = 0usize;
    for round in 0..400 {
        for op in SUPPORTED_OPS {
            let n_in = rng.below(5) as usize;
            let inputs: Vec<Tensor> = (0..n_in).map(|_| tensor(&mut rng)).collect();
            let node = Node {
                name: format!("fuzz{round}"),
                op: op.to_string(),
                domain: String::new(),
                inputs: (0..n_in).map(|i| format!("x{i}")).collect(),
                outputs: (0..1 + rng.below(3)).map(|i| format!("y{i}")).collect(),
                attrs: attrs(&mut rng)
                    .into_iter()
                    .filter(|(n, v)| accepts(op, n, v))
                    .collect(),
            };
            let args: Vec<Option<&Tensor>> = inputs.iter().map(Some).collect();
            let opset = [13, 17, 19, 21][rng.below(4) as usize];
            let r = std::panic::catch_unwind(|| ops::run(&node, opset, &args).is_ok());
            match r {
                Ok(true) => ok += 1,
                Ok(false) => {}
                Err(e) => {
                    let msg = e
                        .downcast_ref::<String>()
                        .cloned()
                        .or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string()))
                        .unwrap_or_default();
                    if !panics.iter().any(|p| p.starts_with(&format!("{op}:"))) {
                        panics.push(format!(
                            "{op}: {msg}\n    {:?}\n    inputs {:?} opset {opset}",
                            node.attrs,
                            inputs
                                .iter()
                                .map(|t| (&t.shape, t.dtype()))
                                .collect::<Vec<_>>()
                        ));
                    }
                }
            }
            ran += 1;
        }
    }
    let _ = std::panic::take_hook();
    eprintln!("{ok} of {ran} random calls succeeded");
    assert!(
        panics.is_empty(),
        "{} ops panicked:\n{}",
        panics.len(),
        panics.join("\n")
    );
    assert!(
        ok > ran / 50,
        "only {ok} of {ran} random calls succeeded: the inputs are too wild to test anything"
    );
}
