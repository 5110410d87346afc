//! Optimiser state in a checkpoint: [`OptimizerState`] and the bytes of `optimizer.bpk`
//! (burn's optimiser record encoding).

use std::path::Path;

use burn::optim::{ModuleOptimizer, OptimizerRecord};
use burn::tensor::Bytes;

use crate::error::{Error, Result};

/// Saved AdamW (or any [`ModuleOptimizer`]) state, ready to be put into a fresh optimiser.
#[derive(Debug)]
pub struct OptimizerState {
    record: OptimizerRecord,
}

impl OptimizerState {
    /// Loads the state into `optimizer` (built from the same optimiser config as the run's);
    /// it attaches to the parameters of the policy returned by the same load.
    pub fn apply(self, optimizer: ModuleOptimizer) -> ModuleOptimizer {
        optimizer.load_record(self.record)
    }

    /// The raw burn record.
    pub fn into_record(self) -> OptimizerRecord {
        self.record
    }
}

/// The bytes of `optimizer.bpk` for `optimizer`'s state.
pub(super) fn encode(optimizer: &ModuleOptimizer) -> Result<Bytes> {
    Ok(optimizer.into_bytes()?)
}

/// The state in the bytes of `optimizer.bpk` (read from `path`, which errors name).
pub(super) fn decode(bytes: Vec<u8>, path: &Path) -> Result<OptimizerState> {
    let record = OptimizerRecord::from_bytes(Bytes::from_bytes_vec(bytes)).map_err(|e| {
        Error::CorruptFile {
            path: path.to_path_buf(),
            reason: e.to_string(),
        }
    })?;
    Ok(OptimizerState { record })
}
