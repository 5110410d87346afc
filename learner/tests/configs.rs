//! Every run config under `configs/` (all but the `dataset_*` ones, which simcore's tests load)
//! loads and validates.

use std::path::Path;

#[test]
fn every_run_config_loads() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        if name.ends_with(".toml") && !name.starts_with("dataset_") {
            learner::config::RunConfig::load(&path).unwrap_or_else(|e| panic!("{e}"));
            n += 1;
        }
    }
    assert!(n >= 3, "found {n} run configs in {}", dir.display());
}
