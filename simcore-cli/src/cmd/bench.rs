//! `simcore bench`: runs the measurements of [`crate::bench`] with a spinner and prints one
//! figure per line; on generated apartments, or with `--scene` on mesh files.

use std::path::PathBuf;

use anyhow::Result;
use indicatif::ProgressBar;

use crate::bench::{BenchConfig, Value};

/// Arguments of `simcore bench`.
#[derive(clap::Args)]
pub struct Args {
    /// Number of train apartments.
    #[arg(long, default_value_t = 5)]
    scenes: u32,
    /// A scene file (.glb, .gltf, .obj) to run on instead of the apartments; repeatable.
    #[arg(long = "scene", value_name = "FILE")]
    files: Vec<PathBuf>,
    /// Frames per resolution per scene.
    #[arg(long, default_value_t = 2000)]
    frames: usize,
    /// Random actions per scene.
    #[arg(long, default_value_t = 20_000)]
    steps: usize,
    /// Start/goal pairs per scene.
    #[arg(long, default_value_t = 200)]
    pairs: usize,
}

/// Measures and prints.
pub fn run(args: Args) -> Result<()> {
    let Args {
        scenes,
        files,
        frames,
        steps,
        pairs,
    } = args;
    let what = if files.is_empty() {
        format!("{scenes} train apartments")
    } else {
        let names: Vec<String> = files.iter().map(|f| f.display().to_string()).collect();
        names.join(", ")
    };
    let cfg = BenchConfig {
        scenes,
        files,
        frames,
        steps,
        pairs,
        ..Default::default()
    };
    let pb = ProgressBar::new_spinner();
    let figures = crate::bench::run(&cfg, |what| pb.set_message(what.to_string()))?;
    pb.finish_and_clear();
    println!("simcore bench: {what}, {frames} frames/resolution/scene, {steps} steps/scene");
    for f in figures {
        match f.value {
            Value::Number(v) => println!("{:<52} {v:>12.1} {}", f.name, f.unit),
            Value::Text(t) => println!("{:<52} {t:>12} {}", f.name, f.unit),
        }
    }
    Ok(())
}
