//! `simcore make-scan-fixture`: writes the deterministic scan-like mesh of
//! [`crate::scan_fixture`] (a tessellated, welded, jittered apartment with vertex colours and a
//! double-sided material) as `.glb` or `.gltf`, for `simcore bench --scene` on a real-size mesh.

use std::path::PathBuf;

use anyhow::{Context, Result};

use crate::scan_fixture::{ScanFixtureConfig, scan_fixture};

/// Arguments of `simcore make-scan-fixture`.
#[derive(clap::Args)]
pub struct Args {
    /// Output file (.glb or .gltf).
    #[arg(long)]
    out: PathBuf,
    /// At least this many triangles.
    #[arg(long, default_value_t = 60_000)]
    triangles: usize,
    /// Train apartment to start from.
    #[arg(long, default_value_t = 0)]
    index: u32,
    /// Largest vertex displacement per axis, in millimetres.
    #[arg(long, default_value_t = 3.0)]
    jitter_mm: f32,
}

/// Generates and writes the fixture.
pub fn run(args: Args) -> Result<()> {
    let cfg = ScanFixtureConfig {
        index: args.index,
        triangles: args.triangles,
        jitter: args.jitter_mm / 1000.0,
    };
    let scene = scan_fixture(&cfg);
    simcore::save_scene(&scene, &args.out)
        .with_context(|| format!("writing the scan fixture to {}", args.out.display()))?;
    println!(
        "wrote {} ({} triangles, {} vertices with colours, from train apartment {})",
        args.out.display(),
        scene.mesh.triangles.len(),
        scene.mesh.positions.len(),
        args.index
    );
    Ok(())
}
