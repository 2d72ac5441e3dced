//! The `.tack` weights file: a model's [`TackConfig`] and its parameters in one checked file.
//!
//! The same bytes load natively and in wasm (fetched or `include_bytes!`), so the format is a
//! plain byte layout, a [`crate::io::container`] with two sections: a JSON header
//! `{"config": TackConfig, "meta": WeightsMeta}` and Burn's burnpack bytes of the module record.
//! The container's checksum catches truncation and damage before Burn sees the parameters; the
//! config in the header builds the module the parameters must fit, so a file for another
//! architecture fails with a shape message instead of loading garbage.
//!
//! A model with the pretrained trunk ([`Trunk::Objectron`], [`Trunk::ObjectronNearest`]) stores
//! its parameters in f16: the trunk's values are f16 to begin with (`scripts/import-trunk`), and
//! halving the head too keeps the page's download small. Every file loads into an f32 model.

use burn::module::{Module, ModuleMapper, Param};
use burn::tensor::{Bytes, DType, Device, Tensor};
use serde::{Deserialize, Serialize};

use super::{ModelError, Tack, TackConfig, Trunk};
use crate::io::container::{ContainerError, Format};

/// Identity of `.tack` weights files.
pub const FORMAT: Format = Format {
    kind: "tack weights",
    magic: *b"TACKWTS\n",
    version: 1,
};

/// Free-form facts about how the weights were made, carried along for the model card.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct WeightsMeta {
    /// Training steps behind these weights.
    #[serde(default)]
    pub steps: u64,
    /// Tasks seen in training.
    #[serde(default)]
    pub tasks: u64,
    /// Anything else worth knowing (data, run name).
    #[serde(default)]
    pub note: String,
    /// The visibility probability at or above which a detection counts as found (issue 28),
    /// chosen on evaluation tasks by `tack eval --set-found-threshold`: the highest-recall one
    /// with a precision of 0.95, or the most precise at `--found-recall`
    /// ([`crate::eval::found`]). Only weights with a visibility head have one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub found_threshold: Option<f64>,
    /// Whether detections carry the head's `hidden` probability (drawn hollow, counted less in
    /// the triangulation). `tack eval --set-found-threshold` sets it only where in sight
    /// against hidden reaches [`crate::eval::found::MIN_HIDDEN_AUC`] on its tasks: a head at
    /// chance there would draw random points hollow.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub reports_hidden: bool,
    /// The appearance refinement that every front end's detector uses unless told otherwise
    /// ([`crate::detect::Detector::with_appearance`]), written by `tack eval --appearance W
    /// --appearance-radius R --set-appearance`. Only weights with a cost volume have one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub appearance: Option<Appearance>,
}

/// The appearance refinement's settings ([`crate::detect::Detector::with_appearance`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Appearance {
    /// How many times the cost volume's cosine map is added to the decoder's logits.
    pub weight: f32,
    /// How far the refined point may move from the decoder's, in the target's σ.
    pub radius: f32,
    /// The least cosine within that radius for the refinement to move the point at all: below
    /// it nothing there looks like the annotation, and the decoder's estimate stands.
    #[serde(default)]
    pub gate: f32,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Header {
    #[serde(deserialize_with = "TackConfig::deserialize_with_defaults")]
    config: TackConfig,
    #[serde(default)]
    meta: WeightsMeta,
}

/// Why a weights file cannot be read or written.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WeightsError {
    /// Not a weights file, or a damaged one.
    #[error(transparent)]
    Container(#[from] ContainerError),
    /// The JSON header is malformed.
    #[error("tack weights header is malformed: {0}")]
    Header(String),
    /// The config cannot build a model.
    #[error(transparent)]
    Config(#[from] ModelError),
    /// The parameters do not fit the config's model (another architecture), or Burn rejected them.
    #[error("tack weights do not fit the model in their header: {0}")]
    Params(String),
}

/// Serialises `model` with the `config` that built it.
pub fn to_bytes(
    model: &Tack,
    config: &TackConfig,
    meta: &WeightsMeta,
) -> Result<Vec<u8>, WeightsError> {
    let header = serde_json::to_vec(&Header {
        config: config.clone(),
        meta: meta.clone(),
    })
    .map_err(|e| WeightsError::Header(e.to_string()))?;
    let model = if matches!(config.trunk, Trunk::Objectron | Trunk::ObjectronNearest) {
        model.clone().map(&mut Cast(DType::F16))
    } else {
        model.clone()
    };
    let params = model
        .into_record()
        .into_bytes()
        .map_err(|e| WeightsError::Params(e.to_string()))?;
    Ok(FORMAT.write(&[&header, &params]))
}

/// Reads the header only: the config and meta, without building the model.
pub fn read_header(bytes: &[u8]) -> Result<(TackConfig, WeightsMeta), WeightsError> {
    let (header, _) = split(bytes)?;
    Ok((header.config, header.meta))
}

/// Builds the model described by `bytes` on `device` and loads its parameters.
pub fn from_bytes(
    bytes: &[u8],
    device: &Device,
) -> Result<(Tack, TackConfig, WeightsMeta), WeightsError> {
    let (header, params) = split(bytes)?;
    let model = header.config.init(device)?;
    let record = burn::store::ModuleRecord::from_bytes(Bytes::from_bytes_vec(params.to_vec()))
        .map_err(|e| WeightsError::Params(e.to_string()))?
        .cast_to_module_dtype();
    let model = model
        .try_load_record(record)
        .map_err(|e| WeightsError::Params(e.to_string()))?;
    Ok((model, header.config, header.meta))
}

/// Casts every float parameter to one dtype.
struct Cast(DType);

impl ModuleMapper for Cast {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let dtype = self.0;
        param.map(|t| t.cast(dtype))
    }
}

/// The same weights with `meta` in place of their own: the parameters' bytes are copied
/// as they are (a threshold chosen after training, [`WeightsMeta::found_threshold`]).
pub fn with_meta(bytes: &[u8], meta: &WeightsMeta) -> Result<Vec<u8>, WeightsError> {
    let (header, params) = split(bytes)?;
    let header = serde_json::to_vec(&Header {
        config: header.config,
        meta: meta.clone(),
    })
    .map_err(|e| WeightsError::Header(e.to_string()))?;
    Ok(FORMAT.write(&[&header, params]))
}

fn split(bytes: &[u8]) -> Result<(Header, &[u8]), WeightsError> {
    let sections = FORMAT.read(bytes, 2)?;
    let header: Header =
        serde_json::from_slice(sections[0]).map_err(|e| WeightsError::Header(e.to_string()))?;
    Ok((header, sections[1]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Distribution, Tensor};

    use crate::model::tests::tiny_config as tiny;

    #[test]
    fn round_trip_keeps_config_and_outputs() {
        let dev = Device::flex();
        let shared = tiny()
            .with_trunk(crate::model::Trunk::Shared)
            .with_stem_stride(2);
        for config in [tiny(), shared] {
            let model = config.init(&dev).unwrap();
            let meta = WeightsMeta {
                steps: 7,
                tasks: 28,
                note: "test".into(),
                found_threshold: Some(0.25),
                reports_hidden: true,
                appearance: Some(Appearance {
                    weight: 15.0,
                    radius: 2.0,
                    gate: 0.5,
                }),
            };
            let bytes = to_bytes(&model, &config, &meta).unwrap();
            let (loaded, c2, m2) = from_bytes(&bytes, &dev).unwrap();
            // A new meta changes the header and nothing else.
            let renoted = WeightsMeta {
                note: "renoted".into(),
                ..meta.clone()
            };
            let again = with_meta(&bytes, &renoted).unwrap();
            assert_eq!(read_header(&again).unwrap(), (config.clone(), renoted));
            assert_eq!(split(&again).unwrap().1, split(&bytes).unwrap().1);
            assert_eq!(c2, config);
            assert_eq!(m2, meta);
            let images = Tensor::<4>::random([2, 3, 15, 20], Distribution::Uniform(0.0, 1.0), &dev);
            let targets =
                Tensor::<4>::random([2, 1, 15, 20], Distribution::Uniform(0.0, 1.0), &dev);
            let a = model.encode(images.clone(), targets.clone());
            let b = loaded.encode(images.clone(), targets);
            assert_eq!(a.clone().into_data(), b.into_data());
            let p = model.decode(a.clone(), images.clone()).heatmap.into_data();
            let q = loaded.decode(a, images).heatmap.into_data();
            assert_eq!(p, q);
        }
    }

    #[test]
    fn pretrained_trunk_models_are_stored_in_half_precision() {
        // The trunk's values are f16 already and come back exactly; the f16 head changes the
        // outputs by f16's rounding only; the file is about half the f32 parameters' size.
        let dev = Device::flex();
        let config = TackConfig::new()
            .with_trunk(crate::model::Trunk::Objectron)
            .with_width(32)
            .with_height(32)
            .with_base_channels(8)
            .with_mlp_hidden(16);
        let model = config
            .init_pretrained(crate::model::objectron::PRETRAINED, &dev)
            .unwrap();
        let bytes = to_bytes(&model, &config, &WeightsMeta::default()).unwrap();
        let f32_bytes = 4 * model.num_params();
        assert!(
            bytes.len() < f32_bytes * 6 / 10,
            "{} of {f32_bytes}",
            bytes.len()
        );
        let (loaded, _, _) = from_bytes(&bytes, &dev).unwrap();
        let images = Tensor::<4>::random([1, 3, 32, 32], Distribution::Uniform(0.0, 1.0), &dev);
        let trunk = |m: &Tack| {
            let net = m.pretrained.as_ref().unwrap();
            net.features(images.clone()).stride16.into_data()
        };
        assert_eq!(trunk(&loaded), trunk(&model));
        let targets = Tensor::<4>::random([1, 1, 32, 32], Distribution::Uniform(0.0, 1.0), &dev);
        let a = model.encode(images.clone(), targets.clone());
        let b = loaded.encode(images, targets);
        let scale: f32 = a.clone().abs().max().into_scalar();
        let gap: f32 = (a - b).abs().max().into_scalar();
        assert!(gap <= 1e-2 * scale.max(1.0), "{gap} against {scale}");
    }

    #[test]
    fn headers_from_before_a_field_existed_take_its_default() {
        // The header of a file written before `norm`, `stem_stride` and `trunk` existed, and a
        // group-norm model's.
        let dev = Device::flex();
        let config = tiny();
        let model = config.init(&dev).unwrap();
        let mut json = serde_json::to_value(&config).unwrap();
        for field in ["norm", "stem_stride", "trunk"] {
            json.as_object_mut().unwrap().remove(field);
        }
        let header = serde_json::to_vec(&serde_json::json!({ "config": json })).unwrap();
        let params = model.clone().into_record().into_bytes().unwrap();
        let (old, _, _) = from_bytes(&FORMAT.write(&[&header, &params]), &dev).unwrap();
        assert_eq!(old.num_params(), model.num_params());
        assert_eq!(
            read_header(&FORMAT.write(&[&header, &params])).unwrap().0,
            config
        );
        let grouped = tiny().with_norm(crate::model::Norm::Group);
        let gn = grouped.init(&dev).unwrap();
        assert!(gn.num_params() > model.num_params());
        let bytes = to_bytes(&gn, &grouped, &WeightsMeta::default()).unwrap();
        let (_, back, _) = from_bytes(&bytes, &dev).unwrap();
        assert_eq!(back.norm, crate::model::Norm::Group);
        // A group-norm file's parameters do not fit a model without norms.
        let header = serde_json::to_vec(&Header {
            config: tiny(),
            meta: WeightsMeta::default(),
        })
        .unwrap();
        let gn_params = gn.into_record().into_bytes().unwrap();
        assert!(from_bytes(&FORMAT.write(&[&header, &gn_params]), &dev).is_err());
    }

    #[test]
    fn damaged_files_are_rejected_with_a_reason() {
        let dev = Device::flex();
        let config = tiny();
        let model = config.init(&dev).unwrap();
        let bytes = to_bytes(&model, &config, &WeightsMeta::default()).unwrap();
        let err = |b: &[u8]| from_bytes(b, &dev).expect_err("must fail").to_string();
        assert_eq!(err(b"hello"), "not a tack weights file");
        assert!(err(&bytes[..bytes.len() / 2]).contains("truncated"));
        let mut flipped = bytes.clone();
        let mid = bytes.len() / 2;
        flipped[mid] ^= 0x40;
        assert!(err(&flipped).contains("corrupt"));
        // A well-framed file whose header is not ours.
        let junk = FORMAT.write(&[b"{\"config\": 3}", b""]);
        assert!(err(&junk).contains("header is malformed"));
    }

    #[test]
    fn parameters_of_another_architecture_are_rejected() {
        // Splice a bigger model's parameters under the tiny config's header.
        let dev = Device::flex();
        let small = tiny();
        let big = tiny().with_base_channels(6).with_max_channels(12);
        let big_bytes = to_bytes(&big.init(&dev).unwrap(), &big, &WeightsMeta::default()).unwrap();
        let big_params = big.init(&dev).unwrap().into_record().into_bytes().unwrap();
        let header = serde_json::to_vec(&Header {
            config: small,
            meta: WeightsMeta::default(),
        })
        .unwrap();
        let spliced = FORMAT.write(&[&header, &big_params]);
        let msg = from_bytes(&spliced, &dev)
            .expect_err("must fail")
            .to_string();
        assert!(msg.contains("do not fit"), "{msg}");
        // The honest file loads.
        assert!(from_bytes(&big_bytes, &dev).is_ok());
    }
}
