//! Pretrained networks' weights as their import scripts write them (`scripts/import-trunk`,
//! `scripts/import-xfeat`): safetensors files of f16 or f32 tensors named as the Burn modules'
//! parameters, read into convolutions by name with their shapes checked.

use burn::module::Param;
use burn::nn::conv::Conv2d;
use burn::tensor::{DType, Device, TensorData};

/// Why pretrained weights cannot be read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PretrainedWeightsError {
    /// Not a safetensors file.
    #[error("pretrained weights are not a safetensors file: {0}")]
    Format(String),
    /// A parameter is missing, of another shape, or not f16/f32.
    #[error("pretrained weights: {0}")]
    Tensor(String),
}

/// A parsed safetensors file.
pub struct NamedTensors<'a>(safetensors::SafeTensors<'a>);

impl<'a> NamedTensors<'a> {
    /// Parses `bytes`.
    pub fn parse(bytes: &'a [u8]) -> Result<Self, PretrainedWeightsError> {
        safetensors::SafeTensors::deserialize(bytes)
            .map(Self)
            .map_err(|e| PretrainedWeightsError::Format(e.to_string()))
    }

    /// The tensor `name` as f32 data, which must have shape `dims`.
    pub fn read(&self, name: &str, dims: &[usize]) -> Result<TensorData, PretrainedWeightsError> {
        let view = self
            .0
            .tensor(name)
            .map_err(|e| PretrainedWeightsError::Tensor(format!("{name}: {e}")))?;
        if view.shape() != dims {
            return Err(PretrainedWeightsError::Tensor(format!(
                "{name} has shape {:?}, the layer {dims:?}",
                view.shape()
            )));
        }
        let dtype = match view.dtype() {
            safetensors::Dtype::F16 => DType::F16,
            safetensors::Dtype::F32 => DType::F32,
            other => {
                return Err(PretrainedWeightsError::Tensor(format!(
                    "{name} is {other:?}, not f16 or f32"
                )));
            }
        };
        Ok(TensorData::from_bytes_vec(view.data().to_vec(), dims.to_vec(), dtype).convert::<f32>())
    }

    /// The largest absolute difference between `got` and the tensor `name` of shape `dims`:
    /// the import scripts' fixtures against the Burn networks' outputs.
    #[cfg(test)]
    pub fn largest_difference(&self, name: &str, dims: &[usize], got: &[f32]) -> f32 {
        let want: Vec<f32> = self
            .read(name, dims)
            .unwrap_or_else(|e| panic!("{e}"))
            .try_to_vec()
            .unwrap_or_else(|e| panic!("{name}: {e:?}"));
        assert_eq!(got.len(), want.len(), "{name}: sizes differ");
        got.iter()
            .zip(&want)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max)
    }

    /// Sets `conv`'s weight and bias to `{name}.weight` and `{name}.bias`.
    pub fn load_conv(
        &self,
        name: &str,
        conv: &mut Conv2d,
        device: &Device,
    ) -> Result<(), PretrainedWeightsError> {
        let weight = self.read(&format!("{name}.weight"), &conv.weight.dims())?;
        conv.weight = Param::from_data(weight, device);
        let bias = conv
            .bias
            .as_ref()
            .map(|b| b.dims())
            .ok_or_else(|| PretrainedWeightsError::Tensor(format!("{name} has no bias")))?;
        conv.bias = Some(Param::from_data(
            self.read(&format!("{name}.bias"), &bias)?,
            device,
        ));
        Ok(())
    }
}
