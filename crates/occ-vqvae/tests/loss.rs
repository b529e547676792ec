//! The losses against the spec's reference vectors, and their gradients against finite
//! differences.

use std::path::PathBuf;

use burn::prelude::*;
use occ_vqvae::loss::{bce_with_logits, lovasz_grad, lovasz_hinge, lovasz_hinge_flat};

/// The repository, found from the package directory cargo gives the running test (`env!`'s is
/// the one the binary was built in, which a target directory shared with another checkout can
/// hand back unchanged).
fn repo() -> PathBuf {
    let package = std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo test sets CARGO_MANIFEST_DIR");
    PathBuf::from(package).join("../..")
}

fn vectors() -> serde_json::Value {
    let path = repo().join("tests/fixtures/reference-vectors.json");
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn floats(v: &serde_json::Value) -> Vec<f32> {
    match v {
        serde_json::Value::Array(items) => items.iter().flat_map(floats).collect(),
        other => vec![other.as_f64().unwrap() as f32],
    }
}

fn device() -> Device {
    Device::flex()
}

fn tensor1(values: &[f32], device: &Device) -> Tensor<1> {
    Tensor::from_data(TensorData::new(values.to_vec(), [values.len()]), device)
}

fn scalar(t: Tensor<1>) -> f32 {
    t.into_scalar::<f32>()
}

#[test]
fn lovasz_grad_matches_the_spec() {
    let v = &vectors()["lovasz"]["grad_example"];
    let got =
        lovasz_grad(tensor1(&floats(&v["gt_sorted"]), &device())).into_data().try_to_vec::<f32>().unwrap();
    let want = floats(&v["grad"]);
    assert_eq!(got.len(), want.len(), "gradient length");
    for (g, w) in got.iter().zip(want) {
        assert!((g - w).abs() < 1e-6, "{got:?}");
    }
}

#[test]
fn lovasz_hinge_matches_the_spec_vectors() {
    let v = &vectors()["lovasz"];
    let d = device();
    for case in ["LH1", "LH2_no_positives", "LH3_all_positive"] {
        let loss = lovasz_hinge_flat(
            tensor1(&floats(&v[case]["logits"]), &d),
            tensor1(&floats(&v[case]["labels"]), &d),
        );
        let want = v[case]["loss"].as_f64().unwrap() as f32;
        assert!((scalar(loss) - want).abs() < 1e-6, "{case}");
    }
    let b = &v["LH4_batch"];
    let logits: Tensor<3> = Tensor::from_data(TensorData::new(floats(&b["logits"]), [2, 2, 2]), &d);
    let labels: Tensor<3> = Tensor::from_data(TensorData::new(floats(&b["labels"]), [2, 2, 2]), &d);
    let per = scalar(lovasz_hinge(logits.clone(), labels.clone(), true));
    let whole = scalar(lovasz_hinge(logits, labels, false));
    assert!((per - b["per_image_true"].as_f64().unwrap() as f32).abs() < 1e-6, "{per}");
    assert!((whole - b["per_image_false"].as_f64().unwrap() as f32).abs() < 1e-6, "{whole}");
    // Ties: the value does not depend on how tied errors are ordered.
    let t = &v["LH5_tie_invariance"];
    let (lg, lb) = (floats(&t["logits"]), floats(&t["labels"]));
    let swapped_logits = [lg[0], lg[2], lg[1], lg[3]];
    let swapped_labels = [lb[0], lb[2], lb[1], lb[3]];
    for (l, y) in [(lg.clone(), lb.clone()), (swapped_logits.to_vec(), swapped_labels.to_vec())] {
        let loss = scalar(lovasz_hinge_flat(tensor1(&l, &d), tensor1(&y, &d)));
        assert!((loss - t["loss"].as_f64().unwrap() as f32).abs() < 1e-6);
    }
    // An empty sample is zero.
    assert_eq!(scalar(lovasz_hinge_flat(tensor1(&[], &d), tensor1(&[], &d))), 0.0);
}

#[test]
fn bce_matches_the_spec_vector_and_is_stable() {
    let v = &vectors()["lovasz"]["BCE1"];
    let d = device();
    let loss = bce_with_logits(tensor1(&floats(&v["logits"]), &d), tensor1(&floats(&v["labels"]), &d));
    assert!((scalar(loss) - v["bce"].as_f64().unwrap() as f32).abs() < 1e-6);
    // Huge logits neither overflow nor lose the margin.
    let loss = scalar(bce_with_logits(tensor1(&[200.0, -200.0], &d), tensor1(&[0.0, 1.0], &d)));
    assert!((loss - 200.0).abs() < 1e-3, "{loss}");
}

/// A loss of logits and labels.
type Loss = dyn Fn(Tensor<1>, Tensor<1>) -> Tensor<1>;

/// Central finite differences of `f` at `x`, per element.
fn finite_differences(f: &dyn Fn(&[f32]) -> f32, x: &[f32], h: f32) -> Vec<f32> {
    (0..x.len())
        .map(|i| {
            let (mut up, mut down) = (x.to_vec(), x.to_vec());
            up[i] += h;
            down[i] -= h;
            (f(&up) - f(&down)) / (2.0 * h)
        })
        .collect()
}

fn autodiff_gradient(loss: &dyn Fn(Tensor<1>) -> Tensor<1>, x: &[f32]) -> Vec<f32> {
    let d = device().autodiff();
    let t = tensor1(x, &d).require_grad();
    let grads = loss(t.clone()).backward();
    t.grad(&grads).unwrap().into_data().try_to_vec::<f32>().unwrap()
}

#[test]
fn gradients_match_finite_differences() {
    // Distinct errors (no ties) so the sorted order is stable under the small perturbation.
    let x = [1.5f32, -0.3, 0.8, -2.0, 0.1, 0.45];
    let labels = [1.0f32, 0.0, 0.0, 1.0, 1.0, 0.0];
    let value = |loss: &Loss, x: &[f32]| scalar(loss(tensor1(x, &device()), tensor1(&labels, &device())));
    let bce = |l: Tensor<1>, y: Tensor<1>| bce_with_logits(l, y);
    let lovasz = |l: Tensor<1>, y: Tensor<1>| lovasz_hinge_flat(l, y);
    let cases: [(&str, &Loss); 2] = [("bce", &bce), ("lovasz", &lovasz)];
    for (name, loss) in cases {
        let numeric = finite_differences(&|x| value(loss, x), &x, 1e-3);
        let analytic = autodiff_gradient(
            &|t| {
                let y = tensor1(&labels, &t.device());
                loss(t, y)
            },
            &x,
        );
        for (a, n) in analytic.iter().zip(&numeric) {
            assert!((a - n).abs() < 2e-3, "{name}: autodiff {analytic:?} vs finite differences {numeric:?}");
        }
    }
}

/// Values and gradients from the PyTorch reference (`scripts/vqvae_reference.py fixtures`),
/// computed there in float64.
#[test]
fn losses_and_gradients_match_the_pytorch_reference() {
    let path = repo().join("tests/fixtures/vqvae-losses.json");
    let fixture: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let device = Device::flex().autodiff();
    type Loss = fn(Tensor<4>, Tensor<4>) -> Tensor<1>;
    let losses: [(&str, Loss); 3] = [
        ("bce", |x, t| bce_with_logits(x, t)),
        ("lovasz_per_sample", |x, t| lovasz_hinge(x, t, true)),
        ("lovasz_whole", |x, t| lovasz_hinge(x, t, false)),
    ];
    for case in fixture["cases"].as_array().unwrap() {
        let name = case["name"].as_str().unwrap();
        let mut shape: Vec<usize> =
            case["shape"].as_array().unwrap().iter().map(|d| d.as_u64().unwrap() as usize).collect();
        while shape.len() < 4 {
            shape.push(1);
        }
        let shape: [usize; 4] = shape.try_into().unwrap();
        let data = |key: &str| TensorData::new(floats(&case[key]), shape);
        for (key, loss) in losses {
            let logits = Tensor::<4>::from_data(data("logits"), &device).require_grad();
            let labels = Tensor::<4>::from_data(data("labels"), &device);
            let value = loss(logits.clone(), labels);
            let grads = value.backward();
            let got = value.into_scalar::<f32>();
            let want = case[key].as_f64().unwrap() as f32;
            assert!((got - want).abs() <= 1e-6 * want.abs().max(1.0), "{name} {key}: {got} vs {want}");
            let grad = logits.grad(&grads).unwrap().into_data().try_to_vec::<f32>().unwrap();
            let want = floats(&case[&format!("{key}_grad")]);
            assert_eq!(grad.len(), want.len(), "{name} {key}: gradient length");
            for (i, (g, w)) in grad.iter().zip(want).enumerate() {
                assert!((g - w).abs() <= 1e-6, "{name} {key} gradient {i}: {g} vs {w}");
            }
        }
    }
}
