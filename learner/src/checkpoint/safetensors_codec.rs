//! Policy weights ↔ safetensors bytes: dtype mapping, the metadata header, encoding the
//! collected parameters, decoding a file into a policy (parameter ids kept) and reading any
//! safetensors file as f32 tensors ([`NamedTensor`]).

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use burn::module::{Module, ParamId};
use burn::tensor::{DType, TensorData};
use safetensors::tensor::{Dtype as StDtype, SafeTensors, TensorView};

use super::meta::{FORMAT_VERSION, to_json};
use super::visitors::{CollectedTensor, Loader, collect_tensors};
use crate::error::{Error, Result};
use policy::{Policy, PolicyConfig};

/// `format` value in the safetensors metadata header of files written here.
pub const SAFETENSORS_FORMAT: &str = "activevln-policy";

/// One tensor read from a safetensors file, as f32.
#[derive(Clone, Debug)]
pub struct NamedTensor {
    /// Module path.
    pub name: String,
    /// Dimensions.
    pub shape: Vec<usize>,
    /// Values in row-major order.
    pub values: Vec<f32>,
}

/// Reads every tensor of a safetensors buffer as f32 (F32, F64, F16 and BF16 are converted).
/// `path` names the source in errors.
pub fn read_safetensors_f32(bytes: &[u8], path: &Path) -> Result<Vec<NamedTensor>> {
    let corrupt = |reason: String| Error::CorruptFile {
        path: path.to_path_buf(),
        reason,
    };
    let st = SafeTensors::deserialize(bytes).map_err(|e| corrupt(e.to_string()))?;
    let mut out: Vec<NamedTensor> = st
        .tensors()
        .into_iter()
        .map(|(name, view)| {
            let values = view_to_f32(&view)
                .ok_or_else(|| corrupt(format!("{name}: unsupported dtype {}", view.dtype())))?;
            Ok(NamedTensor {
                name,
                shape: view.shape().to_vec(),
                values,
            })
        })
        .collect::<Result<_>>()?;
    out.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(out)
}

/// The safetensors dtype of a burn dtype (`Flex32` is stored as `F32`), if it has one.
pub(super) fn st_dtype(d: DType) -> Option<StDtype> {
    Some(match d {
        DType::F64 => StDtype::F64,
        DType::F32 | DType::Flex32 => StDtype::F32,
        DType::F16 => StDtype::F16,
        DType::BF16 => StDtype::BF16,
        DType::I64 => StDtype::I64,
        DType::I32 => StDtype::I32,
        DType::I16 => StDtype::I16,
        DType::I8 => StDtype::I8,
        DType::U64 => StDtype::U64,
        DType::U32 => StDtype::U32,
        DType::U16 => StDtype::U16,
        DType::U8 => StDtype::U8,
        _ => return None,
    })
}

/// The burn dtype of a safetensors dtype, if it has one.
fn burn_dtype(d: StDtype) -> Option<DType> {
    Some(match d {
        StDtype::F64 => DType::F64,
        StDtype::F32 => DType::F32,
        StDtype::F16 => DType::F16,
        StDtype::BF16 => DType::BF16,
        StDtype::I64 => DType::I64,
        StDtype::I32 => DType::I32,
        StDtype::I16 => DType::I16,
        StDtype::I8 => DType::I8,
        StDtype::U64 => DType::U64,
        StDtype::U32 => DType::U32,
        StDtype::U16 => DType::U16,
        StDtype::U8 => DType::U8,
        _ => return None,
    })
}

/// The metadata header every policy safetensors file gets.
pub(super) fn base_header(
    config: &PolicyConfig,
    shape_hash: &str,
) -> Result<HashMap<String, String>> {
    let mut h = HashMap::new();
    h.insert("format".to_owned(), SAFETENSORS_FORMAT.to_owned());
    h.insert("format_version".to_owned(), FORMAT_VERSION.to_string());
    h.insert("policy_config".to_owned(), to_json(config)?);
    h.insert("model_shape_hash".to_owned(), shape_hash.to_owned());
    Ok(h)
}

/// The safetensors bytes of `tensors` (by module path) with the metadata `header`.
pub(super) fn encode_safetensors(
    tensors: &[CollectedTensor],
    header: HashMap<String, String>,
) -> Result<Vec<u8>> {
    let views = tensors
        .iter()
        .map(|t| {
            let dtype = st_dtype(t.data.dtype()).ok_or_else(|| {
                Error::Safetensors(format!(
                    "{}: unsupported dtype {:?}",
                    t.path,
                    t.data.dtype()
                ))
            })?;
            let view = TensorView::new(dtype, t.data.shape().to_vec(), t.data.as_bytes())
                .map_err(|e| Error::Safetensors(format!("{}: {e}", t.path)))?;
            Ok((t.path.clone(), view))
        })
        .collect::<Result<Vec<_>>>()?;
    safetensors::serialize(views, Some(header)).map_err(|e| Error::Safetensors(e.to_string()))
}

/// `policy` with its float parameters (and, where the `param_ids` header has them, their ids)
/// replaced by the tensors of the safetensors `bytes` read from `path`.
pub(super) fn apply_safetensors(policy: Policy, bytes: &[u8], path: &Path) -> Result<Policy> {
    let corrupt = |reason: String| Error::CorruptFile {
        path: path.to_path_buf(),
        reason,
    };
    let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| corrupt(e.to_string()))?;
    let ids: BTreeMap<String, String> =
        match header.metadata().as_ref().and_then(|m| m.get("param_ids")) {
            Some(json) => {
                serde_json::from_str(json).map_err(|e| corrupt(format!("param_ids: {e}")))?
            }
            None => BTreeMap::new(),
        };
    let st = SafeTensors::deserialize(bytes).map_err(|e| corrupt(e.to_string()))?;
    let mut tensors = HashMap::new();
    for (name, view) in st.tensors() {
        let dtype = burn_dtype(view.dtype())
            .ok_or_else(|| corrupt(format!("{name}: unsupported dtype {}", view.dtype())))?;
        let data = if dtype == DType::F32 {
            let values = view_to_f32(&view).unwrap_or_default();
            TensorData::new(values, view.shape().to_vec())
        } else {
            TensorData::from_bytes_vec(view.data().to_vec(), view.shape().to_vec(), dtype)
        };
        let id = ids
            .get(&name)
            .and_then(|s| s.parse::<u64>().ok())
            .map(ParamId::from);
        tensors.insert(name, (data, id));
    }
    load_tensors(policy, tensors, path)
}

/// `policy` with its float parameters replaced by `tensors` (by module path), refused naming
/// `path` and every parameter that is missing, extra or of another shape.
fn load_tensors(
    policy: Policy,
    tensors: HashMap<String, (TensorData, Option<ParamId>)>,
    path: &Path,
) -> Result<Policy> {
    let mut loader = Loader {
        path: Vec::new(),
        tensors,
        problems: Vec::new(),
    };
    let policy = policy.map(&mut loader);
    let mut unused: Vec<&String> = loader.tensors.keys().collect();
    unused.sort();
    for name in unused {
        loader
            .problems
            .push(format!("{name}: in the file but not in the model"));
    }
    if loader.problems.is_empty() {
        Ok(policy)
    } else {
        Err(Error::CorruptFile {
            path: path.to_path_buf(),
            reason: loader.problems.join("; "),
        })
    }
}

/// The policy's float parameters as f32 tensors, in name order (as [`Checkpoint::read_tensors`]
/// gives a checkpoint's).
pub(crate) fn float_weights(policy: &Policy) -> Vec<NamedTensor> {
    let mut out: Vec<NamedTensor> = collect_tensors(policy)
        .into_iter()
        .map(|t| NamedTensor {
            name: t.path,
            shape: t.data.shape().to_vec(),
            values: t
                .data
                .convert::<f32>()
                .try_to_vec::<f32>()
                .expect("converted to f32"),
        })
        .collect();
    out.sort_by(|a, b| a.name.cmp(&b.name));
    out
}

/// `policy` with its float parameters set to `weights` (parameter ids kept); `origin` names
/// the weights' source in errors.
pub(crate) fn with_float_weights(
    policy: Policy,
    weights: &[NamedTensor],
    origin: &Path,
) -> Result<Policy> {
    let tensors = weights
        .iter()
        .map(|t| {
            let data = TensorData::new(t.values.clone(), t.shape.clone());
            (t.name.clone(), (data, None))
        })
        .collect();
    load_tensors(policy, tensors, origin)
}

/// A float tensor's values as f32; `None` for integer dtypes.
fn view_to_f32(view: &TensorView<'_>) -> Option<Vec<f32>> {
    let d = view.data();
    Some(match view.dtype() {
        StDtype::F32 => d
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect(),
        StDtype::F64 => d
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().expect("8-byte chunk")) as f32)
            .collect(),
        StDtype::BF16 => d
            .chunks_exact(2)
            .map(|c| f32::from_bits(u32::from(u16::from_le_bytes([c[0], c[1]])) << 16))
            .collect(),
        StDtype::F16 => d
            .chunks_exact(2)
            .map(|c| f16_to_f32(u16::from_le_bytes([c[0], c[1]])))
            .collect(),
        _ => return None,
    })
}

/// An IEEE 754 half-precision value as f32.
fn f16_to_f32(h: u16) -> f32 {
    let sign = if h & 0x8000 != 0 { -1.0 } else { 1.0 };
    let exp = i32::from((h >> 10) & 0x1f);
    let frac = f32::from(h & 0x3ff);
    sign * match exp {
        0 => frac * 2f32.powi(-24),
        31 if frac == 0.0 => f32::INFINITY,
        31 => f32::NAN,
        e => (1.0 + frac / 1024.0) * 2f32.powi(e - 15),
    }
}
