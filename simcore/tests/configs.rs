//! Every dataset config under `configs/` loads and validates (the launcher's configs are loaded
//! by the learner's tests).

use std::path::Path;

use simcore::datagen::DatasetConfig;

#[test]
fn every_dataset_config_loads() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        if name.starts_with("dataset_") && name.ends_with(".toml") {
            DatasetConfig::load(&path).unwrap_or_else(|e| panic!("{e}"));
            n += 1;
        }
    }
    assert!(n >= 2, "found {n} dataset configs in {}", dir.display());
}

#[test]
fn the_quickstart_dataset_config_is_the_default() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    let cfg = DatasetConfig::load(&dir.join("dataset_quickstart.toml")).unwrap();
    assert_eq!(cfg, DatasetConfig::default());
}
