//! TensorBoard event files beside the JSONL logs: `<run>/tensorboard/events.out.tfevents.*`,
//! the scalars of IL and DAgger training lines, RL iterations and every validation, and the
//! run's figures (training curves, group maps) as images, so that `tensorboard --logdir
//! runs/` shows a run's curves and compares runs.
//!
//! Written here rather than with a crate: the Rust TensorBoard writers on crates.io are
//! inactive (tensorboard-rs since 2022, pulling a protobuf 2 stack and image codecs;
//! syntaxdot-summary likewise), and scalars need three tiny protobuf messages. The format:
//! TFRecord framing (little-endian u64 length, masked CRC-32C of the length, the bytes, masked
//! CRC-32C of the bytes) around `tensorflow.Event` messages — wall_time (1, double), step
//! (2, int64), file_version (3, "brain.Event:2") or summary (5) — whose `Summary` holds
//! `Value`s of a tag (1) and a simple_value (2, float) or an image (4: height 1, width 2,
//! colorspace 3, the encoded PNG 4).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result};

/// The folder of a run's event files.
pub const DIR: &str = "tensorboard";

/// An open event file; each [`EventWriter::scalars`] call is one event, flushed at once so a
/// watching TensorBoard sees it (and a killed run loses nothing written).
pub struct EventWriter {
    file: std::fs::File,
    path: PathBuf,
}

impl EventWriter {
    /// A new event file in `<run_dir>/tensorboard/` (one per process: a resumed run adds one,
    /// and TensorBoard reads a folder's files as one run).
    pub fn create(run_dir: &Path) -> Result<Self> {
        let dir = run_dir.join(DIR);
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let now = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .unwrap_or_default();
        let path = dir.join(format!(
            "events.out.tfevents.{}.activevln.{}",
            now.as_secs(),
            std::process::id()
        ));
        let file =
            std::fs::File::create(&path).with_context(|| format!("creating {}", path.display()))?;
        let mut w = Self { file, path };
        let mut head = Vec::new();
        put_wall_time(&mut head);
        put_bytes(&mut head, 3, b"brain.Event:2");
        w.record(&head)?;
        Ok(w)
    }

    /// Writes `(tag, value)` pairs at `step` as one event; non-finite values are skipped
    /// (TensorBoard would draw them as gaps anyway, and NE of no reachable goal is +inf).
    pub fn scalars<'a>(
        &mut self,
        step: u64,
        values: impl IntoIterator<Item = (&'a str, f64)>,
    ) -> Result<()> {
        let mut summary = Vec::new();
        for (tag, v) in values.into_iter().filter(|(_, v)| v.is_finite()) {
            let mut value = Vec::new();
            put_bytes(&mut value, 1, tag.as_bytes());
            value.push(2 << 3 | 5); // simple_value: fixed32
            value.extend_from_slice(&(v as f32).to_le_bytes());
            put_bytes(&mut summary, 1, &value);
        }
        let mut event = Vec::new();
        put_wall_time(&mut event);
        event.push(2 << 3); // step: varint
        put_varint(&mut event, step);
        put_bytes(&mut event, 5, &summary);
        self.record(&event)
    }

    /// Writes every number of a JSONL log line at `step` as `<prefix>/<field>` (nested
    /// objects joined with `/`), leaving out the fields named in `skip` (the step's own field,
    /// ids): the same figures the JSONL line holds, under the same names.
    pub fn json_line(
        &mut self,
        step: u64,
        prefix: &str,
        line: &impl serde::Serialize,
        skip: &[&str],
    ) -> Result<()> {
        let mut values = Vec::new();
        flatten(prefix, &serde_json::to_value(line)?, skip, &mut values);
        self.scalars(step, values.iter().map(|(t, v)| (t.as_str(), *v)))
    }

    /// Writes the PNG file at `path` as image `tag` at `step` (a figure the run drew).
    pub fn image_file(&mut self, step: u64, tag: &str, path: &Path) -> Result<()> {
        let png = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        let img = image::load_from_memory_with_format(&png, image::ImageFormat::Png)
            .with_context(|| format!("decoding {}", path.display()))?;
        let colorspace = match img.color() {
            image::ColorType::L8 | image::ColorType::L16 => 1,
            image::ColorType::La8 | image::ColorType::La16 => 2,
            image::ColorType::Rgba8 | image::ColorType::Rgba16 => 4,
            _ => 3,
        };
        let mut encoded = Vec::new();
        encoded.push(1 << 3); // height: varint
        put_varint(&mut encoded, u64::from(img.height()));
        encoded.push(2 << 3); // width
        put_varint(&mut encoded, u64::from(img.width()));
        encoded.push(3 << 3); // colorspace
        put_varint(&mut encoded, colorspace);
        put_bytes(&mut encoded, 4, &png);
        let mut value = Vec::new();
        put_bytes(&mut value, 1, tag.as_bytes());
        put_bytes(&mut value, 4, &encoded);
        let mut summary = Vec::new();
        put_bytes(&mut summary, 1, &value);
        let mut event = Vec::new();
        put_wall_time(&mut event);
        event.push(2 << 3);
        put_varint(&mut event, step);
        put_bytes(&mut event, 5, &summary);
        self.record(&event)
    }

    fn record(&mut self, data: &[u8]) -> Result<()> {
        let len = (data.len() as u64).to_le_bytes();
        let mut out = Vec::with_capacity(data.len() + 16);
        out.extend_from_slice(&len);
        out.extend_from_slice(&masked_crc(&len).to_le_bytes());
        out.extend_from_slice(data);
        out.extend_from_slice(&masked_crc(data).to_le_bytes());
        self.file
            .write_all(&out)
            .and_then(|()| self.file.flush())
            .with_context(|| format!("writing {}", self.path.display()))
    }
}

/// The numbers in `v` as `(prefix/path, value)`; booleans count as 0/1, strings are left out.
fn flatten(prefix: &str, v: &serde_json::Value, skip: &[&str], out: &mut Vec<(String, f64)>) {
    match v {
        serde_json::Value::Number(n) => out.extend(n.as_f64().map(|x| (prefix.to_string(), x))),
        serde_json::Value::Bool(b) => out.push((prefix.to_string(), f64::from(u8::from(*b)))),
        serde_json::Value::Object(m) => {
            for (k, x) in m.iter().filter(|(k, _)| !skip.contains(&k.as_str())) {
                flatten(&format!("{prefix}/{k}"), x, skip, out);
            }
        }
        _ => {}
    }
}

/// TFRecord's masked CRC-32C.
fn masked_crc(data: &[u8]) -> u32 {
    let c = crc32c::crc32c(data);
    c.rotate_right(15).wrapping_add(0xa282_ead8)
}

fn put_varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

/// A length-delimited field (strings, bytes, embedded messages).
fn put_bytes(out: &mut Vec<u8>, field: u8, bytes: &[u8]) {
    out.push(field << 3 | 2);
    put_varint(out, bytes.len() as u64);
    out.extend_from_slice(bytes);
}

fn put_wall_time(out: &mut Vec<u8>) {
    let t = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64());
    out.push(1 << 3 | 1); // wall_time: fixed64
    out.extend_from_slice(&t.to_le_bytes());
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// Reads an event file back: every record's framing and both CRCs checked, then the
    /// scalars as (step, tag, value), decoded by a reader written from the protobuf wire format
    /// independently of the writer's helpers.
    pub(crate) fn read_scalars(path: &Path) -> Vec<(u64, String, f32)> {
        let bytes = std::fs::read(path).unwrap();
        let (mut at, mut out) = (0, Vec::new());
        let mut records = 0;
        while at < bytes.len() {
            let len = u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap()) as usize;
            let crc_len = u32::from_le_bytes(bytes[at + 8..at + 12].try_into().unwrap());
            assert_eq!(
                crc_len,
                masked_crc(&bytes[at..at + 8]),
                "length CRC at {at}"
            );
            let data = &bytes[at + 12..at + 12 + len];
            let crc = u32::from_le_bytes(bytes[at + 12 + len..at + 16 + len].try_into().unwrap());
            assert_eq!(crc, masked_crc(data), "data CRC at {at}");
            at += 16 + len;
            records += 1;
            let mut step = 0;
            for (field, v) in fields(data) {
                match (field, v) {
                    (2, Field::Varint(s)) => step = s,
                    (3, Field::Bytes(b)) => assert_eq!(b, b"brain.Event:2"),
                    (5, Field::Bytes(summary)) => {
                        for (_, value) in fields(summary) {
                            let Field::Bytes(value) = value else { panic!() };
                            let (mut tag, mut x) = (String::new(), f32::NAN);
                            for f in fields(value) {
                                match f {
                                    (1, Field::Bytes(t)) => {
                                        tag = String::from_utf8(t.to_vec()).unwrap()
                                    }
                                    (2, Field::Fixed32(b)) => x = f32::from_le_bytes(b),
                                    // An image, read by `read_images`.
                                    (4, Field::Bytes(_)) => {}
                                    other => panic!("unexpected value field {other:?}"),
                                }
                            }
                            if !x.is_nan() {
                                out.push((step, tag, x));
                            }
                        }
                    }
                    _ => {}
                }
            }
        }
        assert!(records >= 1, "no file_version record");
        out
    }

    #[derive(Debug)]
    enum Field<'a> {
        Varint(u64),
        Fixed64,
        Fixed32([u8; 4]),
        Bytes(&'a [u8]),
    }

    fn fields(mut b: &[u8]) -> Vec<(u64, Field<'_>)> {
        let varint = |b: &mut &[u8]| {
            let (mut v, mut shift) = (0u64, 0);
            loop {
                let byte = b[0];
                *b = &b[1..];
                v |= u64::from(byte & 0x7f) << shift;
                if byte < 0x80 {
                    return v;
                }
                shift += 7;
            }
        };
        let mut out = Vec::new();
        while !b.is_empty() {
            let key = varint(&mut b);
            let f = match key & 7 {
                0 => Field::Varint(varint(&mut b)),
                1 => {
                    b = &b[8..];
                    Field::Fixed64
                }
                2 => {
                    let n = varint(&mut b) as usize;
                    let (x, rest) = b.split_at(n);
                    b = rest;
                    Field::Bytes(x)
                }
                5 => {
                    let x = b[..4].try_into().unwrap();
                    b = &b[4..];
                    Field::Fixed32(x)
                }
                w => panic!("wire type {w}"),
            };
            out.push((key >> 3, f));
        }
        out
    }

    /// The one event file a test's writer made under `run_dir`.
    fn only_event_file(run_dir: &Path) -> PathBuf {
        std::fs::read_dir(run_dir.join(DIR))
            .unwrap()
            .next()
            .unwrap()
            .unwrap()
            .path()
    }

    #[test]
    fn json_lines_become_tagged_scalars() {
        let mut out = Vec::new();
        let line = serde_json::json!({"step": 7, "kind": "val", "summary": {"sr": 0.5, "ne": 2.0}, "ok": true});
        flatten("il", &line, &["step"], &mut out);
        out.sort_by(|a, b| a.0.cmp(&b.0));
        assert_eq!(
            out,
            vec![
                ("il/ok".to_string(), 1.0),
                ("il/summary/ne".to_string(), 2.0),
                ("il/summary/sr".to_string(), 0.5)
            ]
        );
    }

    #[test]
    fn crc32c_is_castagnoli() {
        // The check value of CRC-32C (RFC 3720).
        assert_eq!(crc32c::crc32c(b"123456789"), 0xe306_9283);
    }

    #[test]
    fn scalars_read_back_and_non_finite_ones_are_skipped() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = EventWriter::create(dir.path()).unwrap();
        w.scalars(3, [("il/loss", 1.25), ("val/ne", f64::INFINITY)])
            .unwrap();
        w.scalars(300, [("il/loss", 0.5), ("val/sr", 0.125)])
            .unwrap();
        let file = only_event_file(dir.path());
        assert!(
            file.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("events.out.tfevents.")
        );
        assert_eq!(
            read_scalars(&file),
            vec![
                (3, "il/loss".to_string(), 1.25),
                (300, "il/loss".to_string(), 0.5),
                (300, "val/sr".to_string(), 0.125)
            ]
        );
    }

    #[test]
    fn a_figure_reads_back_as_an_image_value() {
        let dir = tempfile::tempdir().unwrap();
        let png = dir.path().join("fig.png");
        image::RgbImage::from_pixel(5, 3, image::Rgb([9, 8, 7]))
            .save(&png)
            .unwrap();
        let mut w = EventWriter::create(dir.path()).unwrap();
        w.image_file(12, "figures/rl_curves", &png).unwrap();
        w.scalars(12, [("rl/reward", 2.0)]).unwrap();
        let file = only_event_file(dir.path());
        assert_eq!(
            read_scalars(&file),
            vec![(12, "rl/reward".to_string(), 2.0)]
        );
        // The image event: summary (5) → value (1) → tag (1) and image (4) → height, width,
        // colorspace, the PNG itself.
        let bytes = std::fs::read(&file).unwrap();
        let (mut at, mut found) = (0, None);
        while at < bytes.len() {
            let len = u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap()) as usize;
            for (field, v) in fields(&bytes[at + 12..at + 12 + len]) {
                let (5, Field::Bytes(summary)) = (field, v) else {
                    continue;
                };
                for (_, value) in fields(summary) {
                    let Field::Bytes(value) = value else { panic!() };
                    let parts = fields(value);
                    if let Some((_, Field::Bytes(img))) = parts.iter().find(|(f, _)| *f == 4) {
                        let img = fields(img);
                        let num = |k| match img.iter().find(|(f, _)| *f == k) {
                            Some((_, Field::Varint(v))) => *v,
                            _ => panic!("field {k}"),
                        };
                        let Some((_, Field::Bytes(encoded))) = img.iter().find(|(f, _)| *f == 4)
                        else {
                            panic!("no encoded image")
                        };
                        found = Some((num(1), num(2), num(3), encoded.to_vec()));
                    }
                }
            }
            at += 16 + len;
        }
        let (h, w_, c, encoded) = found.expect("an image value");
        assert_eq!((h, w_, c), (3, 5, 3));
        assert_eq!(encoded, std::fs::read(&png).unwrap());
    }
}
