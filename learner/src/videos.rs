//! Episode videos: for the first few episodes of every evaluation, a GIF of the agent's view
//! beside the top-down map with its path so far (and the reference path, the goal and its
//! success radius), one frame per primitive step, written as `videos/<log>_<episode>.gif`.
//! The views are rendered again from the trajectory the actor reported (the renderer is
//! deterministic, so they are the frames the agent saw at its turns, and between them the
//! views of the poses it passed).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use image::{Rgb, RgbImage, RgbaImage};
use simcore::Pose;
use simcore::benchmark::Benchmark;
use simcore::dataset::{Episode, PredictionStep};
use simcore::render::{CameraConfig, RenderTarget};
use simcore::topdown::{MapFrame, MapMarker, MapPath, PATH_COLORS, draw_path, render_topdown};

/// Frames a video holds at most (longer episodes are sampled evenly; the last step is kept).
const MAX_FRAMES: usize = 80;
/// Height of a video in pixels: the view is scaled to it, the map drawn at about it.
const HEIGHT: u32 = 192;

/// Writes the videos of the first `count` episodes of `trajectories` (by episode id) into
/// `<run>/videos/`; returns the files written.
pub fn write_eval_videos(
    run_dir: &Path,
    log_name: &str,
    dataset: &Benchmark,
    split: &str,
    camera: &CameraConfig,
    trajectories: &BTreeMap<String, Vec<PredictionStep>>,
    count: usize,
) -> Result<Vec<PathBuf>> {
    if count == 0 || trajectories.is_empty() {
        return Ok(Vec::new());
    }
    let data = dataset.split(split)?;
    let dir = run_dir.join("videos");
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let stem = log_name.trim_end_matches(".jsonl");
    let mut written = Vec::new();
    for (id, steps) in trajectories.iter().take(count) {
        let Some(&i) = data.by_id.get(id) else {
            continue;
        };
        let episode = &data.dataset.episodes[i];
        let safe: String = (id.chars())
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '-' {
                    c
                } else {
                    '_'
                }
            })
            .collect();
        let path = dir.join(format!("{stem}_{safe}.gif"));
        episode_gif(dataset, camera, episode, steps, &path)
            .with_context(|| format!("drawing {}", path.display()))?;
        written.push(path);
    }
    Ok(written)
}

/// One episode's GIF: per step the agent's view (scaled to [`HEIGHT`]) beside the map.
pub fn episode_gif(
    dataset: &Benchmark,
    camera: &CameraConfig,
    episode: &Episode,
    steps: &[PredictionStep],
    out: &Path,
) -> Result<()> {
    let world = dataset.scenes.world(&episode.scene_id, &dataset.navmesh)?;
    let mesh = world.scene.mesh.bounds();
    let extent = mesh.map_or(10.0, |(lo, hi)| (hi.x - lo.x).max(hi.z - lo.z).max(1.0));
    let px_per_m = (HEIGHT as f32 / (extent + 0.6)).clamp(4.0, 64.0);
    let goals: Vec<MapMarker> = (episode.goals.iter())
        .flat_map(|g| {
            [
                MapMarker {
                    position: g.position,
                    color: [230, 60, 60],
                    radius_m: g.radius.unwrap_or(3.0),
                    filled: false,
                },
                MapMarker {
                    position: g.position,
                    color: [230, 60, 60],
                    radius_m: 0.25,
                    filled: true,
                },
            ]
        })
        .collect();
    let reference = MapPath {
        points: episode.reference_path.clone(),
        color: PATH_COLORS[0],
        width_px: 3.0,
    };
    let base = render_topdown(&world, &[reference], &goals, px_per_m);
    let frame = MapFrame::of(&world, px_per_m);
    let picked = sample(steps.len(), MAX_FRAMES);
    let mut target = RenderTarget::default();
    let mut encoder = image::codecs::gif::GifEncoder::new_with_speed(
        std::io::BufWriter::new(
            std::fs::File::create(out).with_context(|| format!("creating {}", out.display()))?,
        ),
        10,
    );
    encoder.set_repeat(image::codecs::gif::Repeat::Infinite)?;
    for (k, &i) in picked.iter().enumerate() {
        let s = &steps[i];
        let view =
            world
                .renderer
                .render_with(&Pose::new(s.position, s.heading), camera, &mut target);
        let view = RgbImage::from_raw(view.width, view.height, view.rgb.clone())
            .context("a rendered frame of the wrong size")?;
        let scale = HEIGHT as f32 / view.height().max(1) as f32;
        let view = image::imageops::resize(
            &view,
            (view.width() as f32 * scale).round() as u32,
            HEIGHT,
            image::imageops::FilterType::Nearest,
        );
        let mut map = base.clone();
        let so_far = MapPath {
            points: steps[..=i].iter().map(|s| s.position).collect(),
            color: PATH_COLORS[1],
            width_px: 2.5,
        };
        draw_path(&mut map, &frame, &so_far);
        let mut canvas = RgbImage::from_pixel(
            view.width() + 4 + map.width(),
            HEIGHT.max(map.height()),
            Rgb([255, 255, 255]),
        );
        image::imageops::replace(&mut canvas, &view, 0, 0);
        image::imageops::replace(&mut canvas, &map, i64::from(view.width()) + 4, 0);
        // The last frame stays a second; the others a tenth.
        let delay = if k + 1 == picked.len() { 1000 } else { 100 };
        let rgba: RgbaImage = image::DynamicImage::ImageRgb8(canvas).into_rgba8();
        encoder.encode_frame(image::Frame::from_parts(
            rgba,
            0,
            0,
            image::Delay::from_numer_denom_ms(delay, 1),
        ))?;
    }
    Ok(())
}

/// At most `max` indices of `0..n`, evenly spread, first and last included.
fn sample(n: usize, max: usize) -> Vec<usize> {
    if n <= max {
        return (0..n).collect();
    }
    let mut v: Vec<usize> = (0..max).map(|k| k * (n - 1) / (max - 1).max(1)).collect();
    v.dedup();
    v
}

#[cfg(test)]
mod tests {
    use super::sample;

    #[test]
    fn long_episodes_are_sampled_evenly_with_both_ends() {
        assert_eq!(sample(4, 10), vec![0, 1, 2, 3]);
        let s = sample(1000, 150);
        assert_eq!((s.len(), s[0], *s.last().unwrap()), (150, 0, 999));
        assert!(s.windows(2).all(|w| w[0] < w[1]));
    }
}
