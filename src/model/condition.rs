//! Conditioning the decoder on the task embedding (paper appendix "Conditioning the Decoder").

use burn::config::Config;
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::sigmoid;
use burn::tensor::{Device, Tensor};

/// How the decoder sees the task embedding `c`.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
#[cfg_attr(not(target_arch = "wasm32"), derive(clap::ValueEnum))]
pub enum Conditioning {
    /// `x · γ(c) + β(c)` before every residual block (the paper's choice).
    Film,
    /// `x · sigmoid(Linear(c))` before every residual block.
    Gate,
    /// `c` tiled over H×W and concatenated to the input image only.
    Concat,
}

/// Configuration of a per-block [`Condition`] for `channels` feature maps.
#[derive(Config, Debug)]
pub struct ConditionConfig {
    /// The conditioning scheme; [`Conditioning::Concat`] has no per-block layer.
    pub kind: Conditioning,
    /// Embedding size K.
    pub embedding_size: usize,
    /// Feature channels modulated.
    pub channels: usize,
}

/// FiLM (Perez et al. 2018): a per-channel scale and shift computed from the embedding.
#[derive(Module, Debug)]
pub struct Film {
    pub(super) gamma: Linear,
    pub(super) beta: Linear,
}

/// Gate: a per-channel sigmoid gate computed from the embedding.
#[derive(Module, Debug)]
pub struct Gate {
    pub(super) gate: Linear,
}

/// A per-block conditioning layer.
#[derive(Module, Debug)]
pub enum Condition {
    /// See [`Conditioning::Film`].
    Film(Film),
    /// See [`Conditioning::Gate`].
    Gate(Gate),
}

impl ConditionConfig {
    /// The layer, or `None` for [`Conditioning::Concat`], which conditions at the input only.
    pub fn init(&self, device: &Device) -> Option<Condition> {
        let linear = || LinearConfig::new(self.embedding_size, self.channels).init(device);
        match self.kind {
            Conditioning::Film => Some(Condition::Film(Film {
                gamma: linear(),
                beta: linear(),
            })),
            Conditioning::Gate => Some(Condition::Gate(Gate { gate: linear() })),
            Conditioning::Concat => None,
        }
    }
}

impl Condition {
    /// # Shapes
    /// - `x`: `[batch, channels, H, W]`
    /// - `embedding`: `[batch, K]`
    /// - output: `[batch, channels, H, W]`
    pub fn forward(&self, x: Tensor<4>, embedding: Tensor<2>) -> Tensor<4> {
        let [batch, channels, _, _] = x.dims();
        match self {
            // γ is parametrised as 1 + Linear(c), the same function family as the paper's
            // Linear(c) with its bias shifted by one, so that an untrained layer passes x through
            // instead of multiplying it by a near-zero random scale.
            Condition::Film(film) => {
                let gamma = film.gamma.forward(embedding.clone()).add_scalar(1.0);
                let beta = film.beta.forward(embedding);
                x * gamma.reshape([batch, channels, 1, 1]) + beta.reshape([batch, channels, 1, 1])
            }
            Condition::Gate(gate) => {
                let g = sigmoid(gate.gate.forward(embedding));
                x * g.reshape([batch, channels, 1, 1])
            }
        }
    }
}

/// Concat conditioning: the embedding tiled over the image and appended as K channels.
///
/// # Shapes
/// - `images`: `[batch, C, H, W]`
/// - `embedding`: `[batch, K]`
/// - output: `[batch, C + K, H, W]`
pub fn concat_embedding(images: Tensor<4>, embedding: Tensor<2>) -> Tensor<4> {
    let [batch, _, height, width] = images.dims();
    let [_, k] = embedding.dims();
    let tiled = embedding
        .reshape([batch, k, 1, 1])
        .expand([batch, k, height, width]);
    Tensor::cat(vec![images, tiled], 1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    fn values(t: Tensor<4>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    #[test]
    fn untrained_film_with_zero_embedding_is_identity_plus_bias() {
        // With c = 0 the linear layers output their biases b_γ, b_β: y = x·(1 + b_γ) + b_β.
        let dev = Device::flex();
        let cond = ConditionConfig::new(Conditioning::Film, 3, 2)
            .init(&dev)
            .unwrap();
        let Condition::Film(film) = &cond else {
            panic!("film expected")
        };
        let bg: Vec<f32> = film
            .gamma
            .bias
            .as_ref()
            .unwrap()
            .val()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let bb: Vec<f32> = film
            .beta
            .bias
            .as_ref()
            .unwrap()
            .val()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let x = Tensor::<4>::from_data(
            TensorData::new(vec![1.0f32, 2.0, 3.0, 4.0], [1, 2, 1, 2]),
            &dev,
        );
        let y = values(cond.forward(x, Tensor::zeros([1, 3], &dev)));
        let expected = [
            1.0 * (1.0 + bg[0]) + bb[0],
            2.0 * (1.0 + bg[0]) + bb[0],
            3.0 * (1.0 + bg[1]) + bb[1],
            4.0 * (1.0 + bg[1]) + bb[1],
        ];
        for (a, b) in y.iter().zip(expected) {
            assert!((a - b).abs() < 1e-6, "{y:?} vs {expected:?}");
        }
    }

    #[test]
    fn gate_scales_into_zero_one() {
        let dev = Device::flex();
        let cond = ConditionConfig::new(Conditioning::Gate, 4, 3)
            .init(&dev)
            .unwrap();
        let x = Tensor::<4>::ones([2, 3, 2, 2], &dev);
        let y = values(cond.forward(
            x,
            Tensor::random([2, 4], burn::tensor::Distribution::Normal(0.0, 3.0), &dev),
        ));
        assert!(y.iter().all(|v| *v > 0.0 && *v < 1.0));
        assert!(
            ConditionConfig::new(Conditioning::Concat, 4, 3)
                .init(&dev)
                .is_none()
        );
    }

    #[test]
    fn concat_tiles_the_embedding() {
        let dev = Device::flex();
        let img = Tensor::<4>::zeros([1, 3, 2, 2], &dev);
        let c = Tensor::<2>::from_data(TensorData::new(vec![5.0f32, -1.0], [1, 2]), &dev);
        let out = concat_embedding(img, c);
        assert_eq!(out.dims(), [1, 5, 2, 2]);
        assert_eq!(
            &values(out)[12..],
            &[5.0, 5.0, 5.0, 5.0, -1.0, -1.0, -1.0, -1.0]
        );
    }
}
