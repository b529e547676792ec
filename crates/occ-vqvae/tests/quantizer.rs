//! The vector quantizer: nearest codes against brute force, the straight-through gradient, where
//! the codebook and commitment gradients go, and dead-code re-initialisation.

use burn::module::Param;
use burn::prelude::*;
use burn::tensor::Distribution;
use occ_vqvae::quantizer::{QuantizerConfig, VectorQuantizer};

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap()
}

fn setup(device: &Device) -> (VectorQuantizer, Tensor<4>) {
    device.seed(3);
    let config = QuantizerConfig::new().with_codes(16).with_dim(4).with_beta(0.25);
    assert_eq!(config.init(device).codebook.dims(), [16, 4]);
    // Codes spread over the latents' range (the reference init is tiny), as a fresh leaf.
    let codes = Tensor::random([16, 4], Distribution::Uniform(-1.0, 1.0), device);
    let quantizer = VectorQuantizer { codebook: Param::from_tensor(codes), beta: config.beta };
    let z = Tensor::random([2, 4, 3, 5], Distribution::Uniform(-1.0, 1.0), device);
    (quantizer, z)
}

#[test]
fn nearest_code_equals_brute_force() {
    let device = Device::flex();
    let (quantizer, z) = setup(&device);
    let indices: Vec<i64> =
        quantizer.nearest(z.clone()).into_data().convert::<i64>().try_to_vec::<i64>().unwrap();
    let codes = values(quantizer.codebook.val());
    let zv = values(z.clone());
    let (b, c, h, w) = (2, 4, 3, 5);
    let mut k = 0;
    for bi in 0..b {
        for hi in 0..h {
            for wi in 0..w {
                let cell: Vec<f32> = (0..c).map(|ci| zv[((bi * c + ci) * h + hi) * w + wi]).collect();
                let best = (0..16)
                    .min_by(|&a, &bb| {
                        let d =
                            |q: usize| (0..c).map(|ci| (cell[ci] - codes[q * c + ci]).powi(2)).sum::<f32>();
                        d(a).total_cmp(&d(bb))
                    })
                    .unwrap();
                assert_eq!(indices[k], best as i64, "cell {k}");
                k += 1;
            }
        }
    }
    // The quantized values are those codes.
    let q = quantizer.quantize(z);
    let lookup = values(quantizer.lookup(q.indices.clone()));
    assert_eq!(values(q.z_q), lookup);
}

#[test]
fn gradients_go_where_they_should() {
    let device = Device::flex().autodiff();
    let (quantizer, z) = setup(&device);
    let z = z.require_grad();
    // Straight through: d sum(z_q) / dz = 1 everywhere.
    let q = quantizer.quantize(z.clone());
    let grads = q.z_q.sum().backward();
    assert!(values(z.grad(&grads).unwrap()).iter().all(|&g| (g - 1.0).abs() < 1e-6));
    // The codebook term moves codes, not the encoder; the commitment term the reverse.
    let q = quantizer.quantize(z.clone());
    let grads = q.codebook_loss.backward();
    assert!(z.grad(&grads).is_none_or(|g| values(g).iter().all(|&v| v == 0.0)));
    let code_grad = values(quantizer.codebook.val().grad(&grads).unwrap());
    assert!(code_grad.iter().any(|&v| v != 0.0));
    let used = quantizer.usage(q.indices.clone());
    for (code, &count) in used.iter().enumerate() {
        let row = &code_grad[code * 4..code * 4 + 4];
        assert_eq!(count == 0, row.iter().all(|&v| v == 0.0), "code {code}: used {count}, grad {row:?}");
    }
    let q = quantizer.quantize(z.clone());
    let grads = q.commitment_loss.backward();
    assert!(values(z.grad(&grads).unwrap()).iter().any(|&v| v != 0.0));
    assert!(quantizer.codebook.val().grad(&grads).is_none_or(|g| values(g).iter().all(|&v| v == 0.0)));
}

#[test]
fn dead_codes_are_reinitialised_from_batch_latents() {
    let device = Device::flex();
    let (quantizer, z) = setup(&device);
    let before = values(quantizer.codebook.val());
    let counts = quantizer.usage(quantizer.nearest(z.clone()));
    assert!(counts.contains(&0), "some codes are unused at this scale");
    let after_q = quantizer.reinit_dead(&counts, z.clone(), 1);
    let after = values(after_q.codebook.val());
    let zv = values(z.clone().permute([0, 2, 3, 1]).reshape([30, 4]));
    for (code, &count) in counts.iter().enumerate() {
        let row = &after[code * 4..code * 4 + 4];
        if count > 0 {
            assert_eq!(row, &before[code * 4..code * 4 + 4], "used codes are kept");
        } else {
            assert!(zv.chunks(4).any(|cell| cell == row), "dead code {code} is a batch latent");
        }
    }
    // Now every dead code sits on a latent, so the next batch uses more codes.
    let used_before = counts.iter().filter(|&&k| k > 0).count();
    let used_after = after_q.usage(after_q.nearest(z)).iter().filter(|&&k| k > 0).count();
    assert!(used_after >= used_before);
}

#[test]
fn reinitialised_codebook_still_learns() {
    let device = Device::flex().autodiff();
    let (quantizer, z) = setup(&device);
    let counts = quantizer.usage(quantizer.nearest(z.clone()));
    let quantizer = quantizer.reinit_dead(&counts, z.clone(), 1);
    let grads = quantizer.quantize(z).loss.backward();
    assert!(
        quantizer.codebook.val().grad(&grads).is_some(),
        "the codebook gets gradients after re-initialisation"
    );
}
