//! [`ProcgenConfig`]: the generator's settings, their validation (every problem listed) and the
//! clamped copy generation works from, so generating never fails.

use serde::{Deserialize, Serialize};

use super::{CLEAR_EXTRA, CORE_TYPES, EXTRA_TYPES};

/// How apartments are generated. Every field has a default (see [`Default`]), so a config file
/// only names what it changes; unknown fields are rejected.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ProcgenConfig {
    /// Fewest rooms (default 3, at least 3).
    pub min_rooms: u32,
    /// Most rooms (default 8, at most 10: the number of distinct room types).
    pub max_rooms: u32,
    /// Shortest room side in metres (default 2.5, at least 2.2).
    pub min_room_side: f32,
    /// Longest room side in metres (default 6.0, at least twice `min_room_side`).
    pub max_room_side: f32,
    /// Wall height = ceiling height in metres (default 2.6).
    pub wall_height: f32,
    /// Wall thickness in metres (default 0.1, at most 0.2).
    pub wall_thickness: f32,
    /// Doorway width in metres (default 1.0).
    pub door_width: f32,
    /// Doorway height in metres (default 2.1, below `wall_height`).
    pub door_height: f32,
    /// Fewest furniture objects per room, space permitting (default 2).
    pub min_furniture: u32,
    /// Most furniture objects per room (default 6).
    pub max_furniture: u32,
    /// Probability of one extra door beyond the spanning tree (default 0.3).
    pub extra_door_prob: f32,
    /// Texture edge length in pixels, 32 or 64 (default 64).
    pub texture_size: u32,
}

impl Default for ProcgenConfig {
    fn default() -> Self {
        Self {
            min_rooms: 3,
            max_rooms: 8,
            min_room_side: 2.5,
            max_room_side: 6.0,
            wall_height: 2.6,
            wall_thickness: 0.1,
            door_width: 1.0,
            door_height: 2.1,
            min_furniture: 2,
            max_furniture: 6,
            extra_door_prob: 0.3,
            texture_size: 64,
        }
    }
}

impl ProcgenConfig {
    /// Checks the config; every problem found is listed, each naming its field.
    pub fn validate(&self) -> Result<(), Vec<String>> {
        let mut p = Vec::new();
        let n_types = (CORE_TYPES.len() + EXTRA_TYPES.len()) as u32;
        if self.min_rooms < 3 {
            p.push(format!(
                "min_rooms is {}, must be at least 3",
                self.min_rooms
            ));
        }
        if self.min_rooms > self.max_rooms {
            p.push(format!(
                "min_rooms ({}) is greater than max_rooms ({})",
                self.min_rooms, self.max_rooms
            ));
        }
        if self.max_rooms > n_types {
            p.push(format!(
                "max_rooms is {}, but there are only {n_types} distinct room types",
                self.max_rooms
            ));
        }
        let finite = [
            ("min_room_side", self.min_room_side),
            ("max_room_side", self.max_room_side),
            ("wall_height", self.wall_height),
            ("wall_thickness", self.wall_thickness),
            ("door_width", self.door_width),
            ("door_height", self.door_height),
            ("extra_door_prob", self.extra_door_prob),
        ];
        for (name, v) in finite {
            if !v.is_finite() {
                p.push(format!("{name} is {v}, must be a finite number"));
            }
        }
        if self.min_room_side < 2.2 {
            p.push(format!(
                "min_room_side is {} m, must be at least 2.2 m",
                self.min_room_side
            ));
        }
        if self.max_room_side < 2.0 * self.min_room_side {
            p.push(format!(
                "max_room_side ({} m) must be at least twice min_room_side ({} m) so rooms can \
                 be split",
                self.max_room_side, self.min_room_side
            ));
        }
        if !(self.wall_height >= 2.0 && self.wall_height <= 5.0) {
            p.push(format!(
                "wall_height is {} m, must be within 2..=5 m",
                self.wall_height
            ));
        }
        if !(self.wall_thickness > 0.0 && self.wall_thickness <= 0.2) {
            p.push(format!(
                "wall_thickness is {} m, must be within (0, 0.2] m",
                self.wall_thickness
            ));
        }
        if self.door_width.is_nan() || self.door_width < 0.6 {
            p.push(format!(
                "door_width is {} m, must be at least 0.6 m",
                self.door_width
            ));
        }
        if self.door_width + CLEAR_EXTRA > self.min_room_side {
            p.push(format!(
                "door_width ({} m) plus {CLEAR_EXTRA} m of margins is wider than the smallest \
                 room side (min_room_side {} m)",
                self.door_width, self.min_room_side
            ));
        }
        if !(self.door_height >= 1.8 && self.door_height < self.wall_height) {
            p.push(format!(
                "door_height ({} m) must be at least 1.8 m and below wall_height ({} m)",
                self.door_height, self.wall_height
            ));
        }
        if self.min_furniture > self.max_furniture {
            p.push(format!(
                "min_furniture ({}) is greater than max_furniture ({})",
                self.min_furniture, self.max_furniture
            ));
        }
        if self.max_furniture > 12 {
            p.push(format!(
                "max_furniture is {}, must be at most 12",
                self.max_furniture
            ));
        }
        if !(0.0..=1.0).contains(&self.extra_door_prob) {
            p.push(format!(
                "extra_door_prob is {}, must be within 0..=1",
                self.extra_door_prob
            ));
        }
        if self.texture_size != 32 && self.texture_size != 64 {
            p.push(format!(
                "texture_size is {}, must be 32 or 64",
                self.texture_size
            ));
        }
        if p.is_empty() { Ok(()) } else { Err(p) }
    }

    /// The nearest config that passes [`validate`](Self::validate) (field by field; a
    /// non-finite value takes its default). Generation uses this, so it never fails.
    pub(super) fn sanitized(&self) -> Self {
        let d = Self::default();
        let fin = |v: f32, dv: f32| if v.is_finite() { v } else { dv };
        let n_types = (CORE_TYPES.len() + EXTRA_TYPES.len()) as u32;
        let min_rooms = self.min_rooms.clamp(3, n_types);
        let min_room_side = fin(self.min_room_side, d.min_room_side).clamp(2.2, 10.0);
        let wall_height = fin(self.wall_height, d.wall_height).clamp(2.0, 5.0);
        let max_furniture = self.max_furniture.min(12);
        Self {
            min_rooms,
            max_rooms: self.max_rooms.clamp(min_rooms, n_types),
            min_room_side,
            max_room_side: fin(self.max_room_side, d.max_room_side).max(2.0 * min_room_side),
            wall_height,
            wall_thickness: fin(self.wall_thickness, d.wall_thickness).clamp(0.01, 0.2),
            door_width: fin(self.door_width, d.door_width)
                .clamp(0.6, (min_room_side - CLEAR_EXTRA).max(0.6)),
            door_height: fin(self.door_height, d.door_height).clamp(1.8, wall_height - 0.05),
            min_furniture: self.min_furniture.min(max_furniture),
            max_furniture,
            extra_door_prob: fin(self.extra_door_prob, d.extra_door_prob).clamp(0.0, 1.0),
            texture_size: if self.texture_size <= 32 { 32 } else { 64 },
        }
    }
}
