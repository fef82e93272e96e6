//! The model: architecture + parameters + Min-Max normalisation, and its safetensors file.
//!
//! The file format is described in `docs/model-format.md` (tensor names, shapes, metadata
//! keys, and a numpy transcription of the forward pass). In short: one safetensors file,
//! little-endian F32 tensors named like a PyTorch `state_dict` (`conv1.weight` `[out, in, 3, 3]`,
//! `conv1.bias`, ..., `fc1.weight` `[out, in]`, ...), and string metadata `format`,
//! `format_version`, `architecture` (JSON [`NetworkConfig`]), `normalization` (JSON
//! [`Normalization`]) and `provenance` (free-form).

use std::collections::HashMap;
use std::path::Path;

use safetensors::tensor::{Dtype, SafeTensorError, SafeTensors, TensorView};

use crate::engine::{self, ConfigError, InputScaling, Network, NetworkConfig, Workspace};
pub use crate::engine::{CommandLimits, Normalization};
use crate::prediction::InputLayout;

/// Where the default CNN lives, relative to the repository root: a link to the model that is
/// best over the evaluation suite (`uuv-lab rank-suites`, docs/evaluation.md).
pub const DEFAULT_MODEL_PATH: &str = "models/default.safetensors";

/// The model file a policy loads when none is given: [`crate::policy::dqn::DRL_MODEL_PATH`]
/// for `drl` (the double DQN's Q-network), [`DEFAULT_MODEL_PATH`] for `cnn`; `None` for a
/// policy without a model (`expert`, the classical planners).
///
/// ```
/// use uuv_inference::{DEFAULT_MODEL_PATH, default_model_path};
/// assert_eq!(default_model_path("cnn"), Some(DEFAULT_MODEL_PATH));
/// assert_eq!(default_model_path("drl"), Some("models/drl.safetensors"));
/// assert_eq!(default_model_path("vfh"), None);
/// ```
pub fn default_model_path(policy: &str) -> Option<&'static str> {
    match policy {
        "cnn" => Some(DEFAULT_MODEL_PATH),
        "drl" => Some(crate::policy::dqn::DRL_MODEL_PATH),
        _ => None,
    }
}
/// Value of the `format` metadata key.
pub const FORMAT_NAME: &str = "uuv-cnn";
/// The newest file format version this build reads and writes (`format_version` metadata
/// key). Version 1: the paper's input. Version 2 adds the `inputs` metadata key (a JSON
/// [`InputLayout`]: predicted scans after the T past ones); a model with the paper's input is
/// still written as version 1, and version-1 files load as before.
pub const FORMAT_VERSION: u32 = 2;
/// Prefix of tensors that a model load skips (optimiser state of a training checkpoint).
pub const OPTIMIZER_PREFIX: &str = "optimizer.";

/// Reading, validating or writing a model file failed.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// The file could not be read.
    #[error("{path}: cannot read model file: {source}")]
    Read {
        /// File.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// The file could not be written.
    #[error("{path}: cannot write model file: {source}")]
    Write {
        /// File.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// The file is shorter (or longer) than its header says: truncated or corrupted.
    #[error("{path}: truncated model file ({detail})")]
    Truncated {
        /// File.
        path: String,
        /// What the container parser found.
        detail: String,
    },
    /// The safetensors container is malformed.
    #[error("{path}: not a valid safetensors file ({detail})")]
    Container {
        /// File.
        path: String,
        /// What the container parser found.
        detail: String,
    },
    /// A required metadata key is absent.
    #[error("{path}: metadata key `{key}` missing")]
    MissingMetadata {
        /// File.
        path: String,
        /// Key.
        key: &'static str,
    },
    /// The file's `format_version` is not one this build reads.
    #[error(
        "{path}: metadata `format_version` = {found:?}, this build reads versions 1 to {supported}"
    )]
    UnsupportedVersion {
        /// File.
        path: String,
        /// Value found.
        found: String,
        /// Version supported.
        supported: u32,
    },
    /// A metadata value cannot be parsed or is inconsistent.
    #[error("{path}: metadata `{key}` invalid: {detail}")]
    BadMetadata {
        /// File.
        path: String,
        /// Key.
        key: &'static str,
        /// Why.
        detail: String,
    },
    /// The architecture is not a valid network.
    #[error("{path}: metadata `architecture` invalid: {source}")]
    Architecture {
        /// File.
        path: String,
        /// Cause.
        source: ConfigError,
    },
    /// A tensor the architecture needs is absent.
    #[error("{path}: tensor `{name}` missing")]
    MissingTensor {
        /// File.
        path: String,
        /// Tensor name.
        name: String,
    },
    /// A tensor the architecture does not have.
    #[error("{path}: unexpected tensor `{name}` (not part of the architecture)")]
    UnexpectedTensor {
        /// File.
        path: String,
        /// Tensor name.
        name: String,
    },
    /// A tensor's shape differs from the architecture's.
    #[error("{path}: tensor `{name}` has shape {found:?}, architecture needs {expected:?}")]
    WrongShape {
        /// File.
        path: String,
        /// Tensor name.
        name: String,
        /// Shape the architecture needs.
        expected: Vec<usize>,
        /// Shape in the file.
        found: Vec<usize>,
    },
    /// A tensor is not F32.
    #[error("{path}: tensor `{name}` has dtype {found}, expected F32")]
    WrongDtype {
        /// File.
        path: String,
        /// Tensor name.
        name: String,
        /// Dtype in the file.
        found: String,
    },
    /// A weight is NaN or infinite.
    #[error("{path}: tensor `{name}` element {index} is not finite ({value})")]
    NonFinite {
        /// File.
        path: String,
        /// Tensor name.
        name: String,
        /// Flat index (PyTorch order).
        index: usize,
        /// The value.
        value: f32,
    },
    /// The parameter vector handed to [`Model::new`] has the wrong length.
    #[error("{origin}: {found} parameters given, architecture has {expected}")]
    ParamCount {
        /// Where the parameters came from.
        origin: String,
        /// Architecture's count.
        expected: usize,
        /// Given count.
        found: usize,
    },
}

/// A network with its parameters and normalisation: what the runtime loads.
#[derive(Clone, Debug)]
pub struct Model {
    network: Network,
    params: Vec<f32>,
    normalization: Normalization,
    scaling: InputScaling,
    provenance: String,
    inputs: InputLayout,
    /// The first dense layer's weights in half precision, for [`Model::forward`], under
    /// [`engine::DenseStorage::F16`].
    dense16: Option<Vec<u16>>,
}

/// Checks that `layout` is valid and, for predicted scans, that `network` reads its grid.
pub(crate) fn check_inputs(network: &Network, layout: &InputLayout) -> Result<(), String> {
    layout.validate()?;
    let c = network.config();
    // The paper's input constrains nothing here: the policy checks its shape.
    if !layout.is_standard() && c.input_height != shared_types::BEAM_COUNT
        || c.input_width != layout.grid_width()
    {
        return Err(format!(
            "the layout needs a grid of {}x{} (T = {} scans and {} predicted), the architecture \
             reads {}x{}",
            shared_types::BEAM_COUNT,
            layout.grid_width(),
            shared_types::HISTORY_T,
            layout.predicted_horizons_s.len(),
            c.input_height,
            c.input_width
        ));
    }
    Ok(())
}

impl Model {
    /// Assembles a model; checks parameter count, finiteness and the normalisation's sizes.
    pub fn new(
        network: Network,
        params: Vec<f32>,
        normalization: Normalization,
        provenance: impl Into<String>,
    ) -> Result<Self, ModelError> {
        let origin = "Model::new".to_string();
        if params.len() != network.param_count() {
            return Err(ModelError::ParamCount {
                origin,
                expected: network.param_count(),
                found: params.len(),
            });
        }
        for t in network.tensors() {
            if let Some(i) =
                params[t.offset..t.offset + t.len()].iter().position(|v| !v.is_finite())
            {
                let value = params[t.offset + i];
                return Err(ModelError::NonFinite { path: origin, name: t.name, index: i, value });
            }
        }
        normalization.check(network.config()).map_err(|detail| ModelError::BadMetadata {
            path: origin,
            key: "normalization",
            detail,
        })?;
        let scaling = InputScaling::new(&normalization);
        let m = Self {
            network,
            params,
            normalization,
            scaling,
            provenance: provenance.into(),
            inputs: InputLayout::standard(),
            dense16: None,
        };
        Ok(m.with_dense_storage(engine::process_dense().unwrap_or_default()))
    }

    /// The same model with its batch-1 forward's first dense layer stored as `storage` (by
    /// default the process's, [`engine::process_dense`]: `UUV_CNN_DENSE`). Half precision
    /// converts the layer's weights once, here.
    pub fn with_dense_storage(mut self, storage: engine::DenseStorage) -> Self {
        self.dense16 = match storage {
            engine::DenseStorage::F32 => None,
            engine::DenseStorage::F16 => {
                Some(engine::dense_weights_f16(&self.network, &self.params))
            }
        };
        self
    }

    /// How [`Model::forward`] stores the first dense layer's weights.
    pub fn dense_storage(&self) -> engine::DenseStorage {
        match self.dense16 {
            Some(_) => engine::DenseStorage::F16,
            None => engine::DenseStorage::F32,
        }
    }

    /// The same model reading the inputs of `layout` (the paper's input by default); the
    /// architecture's grid must be 80 x `layout.grid_width()`.
    pub fn with_inputs(mut self, layout: InputLayout) -> Result<Self, ModelError> {
        check_inputs(&self.network, &layout).map_err(|detail| ModelError::BadMetadata {
            path: "Model::with_inputs".to_string(),
            key: "inputs",
            detail,
        })?;
        self.inputs = layout;
        Ok(self)
    }

    /// The inputs the model reads.
    pub fn inputs(&self) -> &InputLayout {
        &self.inputs
    }

    /// A seeded, untrained model (He initialisation, standard normalisation with default
    /// command limits), so the runtime can be exercised before a trained model exists.
    pub fn random(config: NetworkConfig, seed: u64) -> Result<Self, ConfigError> {
        let network = Network::new(config)?;
        let params = network.init_params(seed);
        let norm = Normalization::standard(network.config(), CommandLimits::default());
        Ok(Self::new(network, params, norm, format!("random initialisation, seed {seed}"))
            .expect("fresh parameters are finite and sized"))
    }

    /// The architecture.
    pub fn network(&self) -> &Network {
        &self.network
    }
    /// The flat parameter vector (internal layout, see [`crate::engine`]).
    pub fn params(&self) -> &[f32] {
        &self.params
    }
    /// The normalisation.
    pub fn normalization(&self) -> &Normalization {
        &self.normalization
    }
    /// The precomputed input scaling.
    pub fn scaling(&self) -> &InputScaling {
        &self.scaling
    }
    /// Free-form training provenance.
    pub fn provenance(&self) -> &str {
        &self.provenance
    }
    /// Output limits: (min, max) of output `i` in physical units.
    pub fn output_range(&self, i: usize) -> (f32, f32) {
        (self.normalization.output_min[i], self.normalization.output_max[i])
    }

    /// A batch-1 workspace for [`Model::forward`] (allocates; do it once).
    pub fn workspace(&self) -> Workspace {
        Workspace::new(&self.network, 1)
    }

    /// Batch-1 forward on the calling thread, allocation-free: raw `grid` (H * W values,
    /// `[beam][scan]`, oldest scan first) and `side`, de-normalised outputs into `out`; the
    /// first dense layer in half precision under [`engine::DenseStorage::F16`].
    /// Sets FTZ/DAZ on the calling thread (cheap).
    pub fn forward(&self, ws: &mut Workspace, grid: &[f32], side: &[f32], out: &mut [f32]) {
        engine::enable_flush_denormals();
        let (net, p, sc) = (&self.network, &self.params, &self.scaling);
        let y = match &self.dense16 {
            Some(h) => engine::forward_dense_f16(net, p, h, sc, grid, side, ws),
            None => engine::forward(net, p, sc, grid, side, 1, ws, None),
        };
        for (i, o) in out.iter_mut().enumerate().take(self.network.outputs()) {
            *o = self.normalization.denormalize_output(i, y[i]);
        }
    }

    /// Batched forward of `n` samples on `threads` threads (each with its own workspace,
    /// allocated per call); de-normalised outputs, `outputs` per sample, into `out`.
    pub fn predict(&self, grid: &[f32], side: &[f32], n: usize, threads: usize, out: &mut [f32]) {
        let mut workers: Vec<Workspace> = (0..threads.max(1))
            .map(|_| Workspace::new(&self.network, engine::DEFAULT_CHUNK))
            .collect();
        engine::forward_batch(
            &self.network,
            &self.params,
            &self.scaling,
            grid,
            side,
            n,
            &mut workers,
            out,
        );
        let no = self.network.outputs();
        for s in 0..n {
            for i in 0..no {
                out[s * no + i] = self.normalization.denormalize_output(i, out[s * no + i]);
            }
        }
    }

    /// Loads and validates a model file.
    pub fn load(path: &Path) -> Result<Self, ModelError> {
        let bytes = std::fs::read(path)
            .map_err(|source| ModelError::Read { path: path.display().to_string(), source })?;
        Self::from_bytes(&bytes, &path.display().to_string())
    }

    /// Parses and validates a model from the bytes of a file; `origin` names it in errors.
    pub fn from_bytes(bytes: &[u8], origin: &str) -> Result<Self, ModelError> {
        let (model, _) = parse(bytes, origin)?;
        Ok(model)
    }

    /// Writes the model file (atomically: a temporary file renamed over `path`).
    pub fn save(&self, path: &Path) -> Result<(), ModelError> {
        let bytes = self.to_bytes(&[], &[]);
        write_atomic(path, &bytes)
    }

    /// The file bytes, with optional extra tensors (`name`, flat data) and metadata pairs
    /// (used by training checkpoints).
    pub fn to_bytes(
        &self,
        extra_tensors: &[(String, Vec<f32>)],
        extra_meta: &[(String, String)],
    ) -> Vec<u8> {
        let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
        let conv = self.network.conv_layers();
        for t in self.network.tensors() {
            let data = &self.params[t.offset..t.offset + t.len()];
            let torch: Vec<f32> = if t.shape.len() == 4 {
                let (cout, cin) = (t.shape[0], t.shape[1]);
                debug_assert!(conv.iter().any(|l| l.w_off == t.offset));
                internal_to_torch_conv(data, cout, cin)
            } else {
                data.to_vec()
            };
            owned.push((t.name, t.shape, f32_bytes(&torch)));
        }
        for (name, data) in extra_tensors {
            owned.push((name.clone(), vec![data.len()], f32_bytes(data)));
        }
        let mut meta = HashMap::new();
        meta.insert("format".to_string(), FORMAT_NAME.to_string());
        if self.inputs.is_standard() {
            meta.insert("format_version".to_string(), "1".to_string());
        } else {
            meta.insert("format_version".to_string(), FORMAT_VERSION.to_string());
            meta.insert(
                "inputs".to_string(),
                serde_json::to_string(&self.inputs).expect("serialisable"),
            );
        }
        meta.insert(
            "architecture".to_string(),
            serde_json::to_string(self.network.config()).expect("serialisable"),
        );
        meta.insert(
            "normalization".to_string(),
            serde_json::to_string(&self.normalization).expect("serialisable"),
        );
        meta.insert("provenance".to_string(), self.provenance.clone());
        for (k, v) in extra_meta {
            meta.insert(k.clone(), v.clone());
        }
        let views: Vec<(String, TensorView<'_>)> = owned
            .iter()
            .map(|(n, s, d)| (n.clone(), TensorView::new(Dtype::F32, s.clone(), d).expect("sized")))
            .collect();
        safetensors::tensor::serialize(views, Some(meta)).expect("valid tensors")
    }
}

pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ModelError> {
    let err = |source| ModelError::Write { path: path.display().to_string(), source };
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(err)?;
    }
    let tmp = path.with_extension("safetensors.tmp");
    std::fs::write(&tmp, bytes).map_err(err)?;
    std::fs::rename(&tmp, path).map_err(err)
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// `[out][tap][in]` -> `[out][in][kh][kw]`.
pub(crate) fn internal_to_torch_conv(w: &[f32], cout: usize, cin: usize) -> Vec<f32> {
    let mut t = vec![0.0; w.len()];
    for o in 0..cout {
        for tap in 0..9 {
            for c in 0..cin {
                t[(o * cin + c) * 9 + tap] = w[(o * 9 + tap) * cin + c];
            }
        }
    }
    t
}

/// `[out][in][kh][kw]` -> `[out][tap][in]`.
pub(crate) fn torch_to_internal_conv(t: &[f32], cout: usize, cin: usize) -> Vec<f32> {
    let mut w = vec![0.0; t.len()];
    for o in 0..cout {
        for c in 0..cin {
            for tap in 0..9 {
                w[(o * 9 + tap) * cin + c] = t[(o * cin + c) * 9 + tap];
            }
        }
    }
    w
}

/// What a parse leaves besides the model: the metadata and the optimiser tensors.
#[derive(Debug, Default)]
pub(crate) struct Extras {
    pub meta: HashMap<String, String>,
    pub tensors: HashMap<String, Vec<f32>>,
}

fn read_f32(view: &TensorView<'_>) -> Vec<f32> {
    view.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect()
}

pub(crate) fn parse(bytes: &[u8], origin: &str) -> Result<(Model, Extras), ModelError> {
    let path = origin.to_string();
    let st = SafeTensors::deserialize(bytes).map_err(|e| match e {
        SafeTensorError::HeaderTooSmall
        | SafeTensorError::InvalidHeaderLength
        | SafeTensorError::MetadataIncompleteBuffer => ModelError::Truncated {
            path: path.clone(),
            detail: format!("{e}; {} bytes", bytes.len()),
        },
        other => ModelError::Container { path: path.clone(), detail: other.to_string() },
    })?;
    let (_, header) = SafeTensors::read_metadata(bytes)
        .map_err(|e| ModelError::Container { path: path.clone(), detail: e.to_string() })?;
    let meta = header.metadata().clone().unwrap_or_default();
    let get = |key: &'static str| {
        meta.get(key).ok_or(ModelError::MissingMetadata { path: path.clone(), key })
    };
    let format = get("format")?;
    if format != FORMAT_NAME {
        return Err(ModelError::BadMetadata {
            path: path.clone(),
            key: "format",
            detail: format!("{format:?}, expected {FORMAT_NAME:?}"),
        });
    }
    let version = get("format_version")?;
    let version = match version.trim().parse::<u32>() {
        Ok(v @ 1..=FORMAT_VERSION) => v,
        _ => {
            return Err(ModelError::UnsupportedVersion {
                path: path.clone(),
                found: version.clone(),
                supported: FORMAT_VERSION,
            });
        }
    };
    let config: NetworkConfig = serde_json::from_str(get("architecture")?).map_err(|e| {
        ModelError::BadMetadata { path: path.clone(), key: "architecture", detail: e.to_string() }
    })?;
    let network = Network::new(config)
        .map_err(|source| ModelError::Architecture { path: path.clone(), source })?;
    let normalization: Normalization =
        serde_json::from_str(get("normalization")?).map_err(|e| ModelError::BadMetadata {
            path: path.clone(),
            key: "normalization",
            detail: e.to_string(),
        })?;
    normalization.check(network.config()).map_err(|detail| ModelError::BadMetadata {
        path: path.clone(),
        key: "normalization",
        detail,
    })?;
    let provenance = meta.get("provenance").cloned().unwrap_or_default();
    let inputs = match (version, meta.get("inputs")) {
        (1, None) => InputLayout::standard(),
        (1, Some(_)) => {
            return Err(ModelError::BadMetadata {
                path: path.clone(),
                key: "inputs",
                detail: "a version-1 file has no `inputs` (the paper's input); version 2 has"
                    .to_string(),
            });
        }
        (_, None) => return Err(ModelError::MissingMetadata { path: path.clone(), key: "inputs" }),
        (_, Some(text)) => serde_json::from_str(text).map_err(|e| ModelError::BadMetadata {
            path: path.clone(),
            key: "inputs",
            detail: e.to_string(),
        })?,
    };
    check_inputs(&network, &inputs).map_err(|detail| ModelError::BadMetadata {
        path: path.clone(),
        key: "inputs",
        detail,
    })?;

    let specs = network.tensors();
    let mut extras = Extras::default();
    for (name, view) in st.iter() {
        if name.starts_with(OPTIMIZER_PREFIX) {
            if view.dtype() != Dtype::F32 {
                return Err(ModelError::WrongDtype {
                    path,
                    name: name.to_string(),
                    found: format!("{:?}", view.dtype()),
                });
            }
            extras.tensors.insert(name.to_string(), read_f32(&view));
        } else if !specs.iter().any(|s| s.name == name) {
            return Err(ModelError::UnexpectedTensor { path, name: name.to_string() });
        }
    }
    let mut params = vec![0.0f32; network.param_count()];
    for spec in &specs {
        let view = st.tensor(&spec.name).map_err(|_| ModelError::MissingTensor {
            path: path.clone(),
            name: spec.name.clone(),
        })?;
        if view.dtype() != Dtype::F32 {
            return Err(ModelError::WrongDtype {
                path,
                name: spec.name.clone(),
                found: format!("{:?}", view.dtype()),
            });
        }
        if view.shape() != spec.shape.as_slice() {
            return Err(ModelError::WrongShape {
                path,
                name: spec.name.clone(),
                expected: spec.shape.clone(),
                found: view.shape().to_vec(),
            });
        }
        let data = read_f32(&view);
        if let Some(i) = data.iter().position(|v| !v.is_finite()) {
            return Err(ModelError::NonFinite {
                path,
                name: spec.name.clone(),
                index: i,
                value: data[i],
            });
        }
        let internal = if spec.shape.len() == 4 {
            torch_to_internal_conv(&data, spec.shape[0], spec.shape[1])
        } else {
            data
        };
        params[spec.offset..spec.offset + spec.len()].copy_from_slice(&internal);
    }
    extras.meta = meta.clone();
    let scaling = InputScaling::new(&normalization);
    let m = Model { network, params, normalization, scaling, provenance, inputs, dense16: None };
    Ok((m.with_dense_storage(engine::process_dense().unwrap_or_default()), extras))
}
