//! Why a checkpoint does not fit a model: the parameters whose shapes differ, the config
//! fields that differ, and top-level differences of two JSON objects in general.

use std::collections::{BTreeMap, BTreeSet};

use super::meta::ParamShape;
use super::visitors::shape_hash;
use policy::PolicyConfig;

/// `None` when names and shapes agree, else one `name: checkpoint [..] vs model [..]` entry per
/// differing parameter (at most 12, then a count) and both shape hashes.
pub(super) fn shape_differences(
    ckpt: &[ParamShape],
    model: &[(String, Vec<usize>)],
) -> Option<String> {
    let model_map: BTreeMap<&str, &Vec<usize>> =
        model.iter().map(|(n, s)| (n.as_str(), s)).collect();
    let ckpt_map: BTreeMap<&str, &Vec<usize>> =
        ckpt.iter().map(|p| (p.name.as_str(), &p.shape)).collect();
    let mut diffs = Vec::new();
    for p in ckpt {
        match model_map.get(p.name.as_str()) {
            Some(s) if **s == p.shape => {}
            Some(s) => diffs.push(format!(
                "{}: checkpoint {:?} vs model {s:?}",
                p.name, p.shape
            )),
            None => diffs.push(format!(
                "{}: checkpoint {:?} vs model absent",
                p.name, p.shape
            )),
        }
    }
    for (name, s) in model {
        if !ckpt_map.contains_key(name.as_str()) {
            diffs.push(format!("{name}: checkpoint absent vs model {s:?}"));
        }
    }
    if diffs.is_empty() {
        return None;
    }
    let n = diffs.len();
    let mut text = diffs.into_iter().take(12).collect::<Vec<_>>().join("; ");
    if n > 12 {
        text.push_str(&format!("; and {} more", n - 12));
    }
    let model_desc: Vec<ParamShape> = model
        .iter()
        .map(|(name, shape)| ParamShape {
            name: name.clone(),
            shape: shape.clone(),
            dtype: ckpt
                .first()
                .map_or_else(|| "F32".to_owned(), |p| p.dtype.clone()),
        })
        .collect();
    text.push_str(&format!(
        " ({n} parameters differ; checkpoint shape hash {}, model shape hash {})",
        short(&shape_hash(ckpt)),
        short(&shape_hash(&model_desc))
    ));
    Some(text)
}

/// `details` followed by the config fields in which `ckpt` and `model` differ, if any.
pub(super) fn with_config_differences(
    details: String,
    ckpt: &PolicyConfig,
    model: &PolicyConfig,
) -> String {
    let (Ok(a), Ok(b)) = (serde_json::to_value(ckpt), serde_json::to_value(model)) else {
        return details;
    };
    let diffs = json_differences(&a, &b);
    if diffs.is_empty() {
        return details;
    }
    let cfg: Vec<String> = diffs
        .iter()
        .map(|(k, x, y)| format!("{k}: checkpoint {x} vs model {y}"))
        .collect();
    format!("{details}; config differs: {}", cfg.join(", "))
}

/// Top-level fields of two JSON objects that differ: `(field, a, b)`, absent shown as `-`.
pub(super) fn json_differences(
    a: &serde_json::Value,
    b: &serde_json::Value,
) -> Vec<(String, String, String)> {
    let empty = serde_json::Map::new();
    let oa = a.as_object().unwrap_or(&empty);
    let ob = b.as_object().unwrap_or(&empty);
    let keys: BTreeSet<&String> = oa.keys().chain(ob.keys()).collect();
    keys.into_iter()
        .filter_map(|k| {
            let (x, y) = (oa.get(k), ob.get(k));
            (x != y).then(|| {
                let show =
                    |v: Option<&serde_json::Value>| v.map_or("-".to_owned(), |v| v.to_string());
                (k.clone(), show(x), show(y))
            })
        })
        .collect()
}

/// The first 12 characters of a hash, for messages.
fn short(hash: &str) -> &str {
    &hash[..hash.len().min(12)]
}
