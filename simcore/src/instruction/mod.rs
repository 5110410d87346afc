//! Grounded R2R-style instruction generation from expert paths (the speaker that stands in for
//! R2R's human annotators).
//!
//! Three stages:
//!
//! 1. **Visibility** ([`ObjectLookup`], [`visible_objects`]): the objects seen in the agent's
//!    forward view, with their pixel counts, from the renderer's per-pixel triangle ids and the
//!    scene's segments. A landmark counts as visible from a pose when it covers at least
//!    [`InstructionConfig::min_pixels`] pixels (12 at the agent's 64×64, HFOV 90° camera).
//! 2. **Path analysis** ([`analyze_path`]): from the dense expert poses (one per primitive action)
//!    and the actions, the rooms traversed, the turns (yaw accumulated between forward runs,
//!    classified by [`InstructionConfig`]'s thresholds), the landmarks passed (visible, near the
//!    path and nameable without ambiguity), the stop landmark and the final room.
//! 3. **Realisation** ([`generate_instructions`]): the analysis becomes a plan of clauses (exit,
//!    enter, traverse, turn, go straight, pass, stop), each rendered with a template from the
//!    registry [`PATTERNS`] and synonyms for verbs and prepositions, then grouped into sentences
//!    joined with "and" / "then". Detail varies per instruction (intermediate landmarks and
//!    straight legs are sometimes left out), so the instructions of one path differ.
//!
//! Grounding guarantees: every landmark named is visible from at least one pose of the path,
//! every room named is on the path, and every turn word ("left", "right", "around", with
//! "slight"/"slightly"/"bear"/"veer" for slight turns) names an actual turn of the path, in
//! order. The words "left", "right" and "around" appear in no other role. Everything is
//! deterministic given the random generator's state.
//!
//! # Files
//!
//! * `visibility.rs`: stage 1, [`ObjectLookup`] and [`visible_objects`].
//! * `analysis.rs`: stage 2, [`analyze_path`] and what it finds ([`PathAnalysis`]), and the
//!   unambiguous names of objects.
//! * `templates.rs`: the template table [`PATTERNS`] alone, so wording changes touch one file.
//! * `realise.rs`: stage 3, clause plans, slot filling, sentences, [`generate_instructions`].
//! * this file: [`InstructionConfig`], the thresholds shared by all three stages.

mod analysis;
mod realise;
mod templates;
#[cfg(test)]
mod tests;
mod visibility;

use crate::render::CameraConfig;

pub use analysis::{PathAnalysis, RoomVisit, Sighting, TurnEvent, TurnKind, analyze_path};
pub use realise::{
    GeneratedInstruction, MAX_WORDS, MIN_WORDS, generate_from_analysis, generate_instructions,
    generate_instructions_with,
};
pub use templates::{PATTERNS, Pattern, PatternKind};
pub use visibility::{ObjectLookup, visible_objects};

/// Thresholds of the path analysis. The defaults suit R2R-CE's 15° / 0.25 m actions and the
/// agent's 64×64 camera.
#[derive(Clone, Debug, PartialEq)]
pub struct InstructionConfig {
    /// The camera landmarks are seen with (default: [`CameraConfig::default`], the agent's).
    pub camera: CameraConfig,
    /// Fewest pixels an object must cover in one view to count as visible (default 12).
    pub min_pixels: u32,
    /// Smallest accumulated yaw change, in degrees, that is mentioned as a slight turn
    /// (default 22.5: with 15° turns, two turn actions). The defaults lie halfway between
    /// multiples of 15° so that rounding never decides a class.
    pub slight_turn_deg: f32,
    /// Smallest yaw change that is a full "turn left/right" (default 52.5: 60° and more).
    pub turn_deg: f32,
    /// Smallest yaw change that is "turn around" (default 142.5: 150° and more).
    pub around_deg: f32,
    /// Turns separated by forward runs merge into one while the walking inside the merged turn
    /// totals less than this, metres (default 0.8).
    pub min_leg_m: f32,
    /// Farthest a passed landmark may be from the path, metres (default 2.0).
    pub pass_distance_m: f32,
    /// Farthest the stop landmark may be from the goal, metres (default 2.0).
    pub stop_distance_m: f32,
    /// The stop landmark must be visible from a pose within this walking distance of the goal,
    /// metres (default 1.5).
    pub final_window_m: f32,
    /// Stop landmarks at most this far from the goal may be "next to" / "beside" / "by" it
    /// (default 1.0); farther ones are "near" / "in front of" it.
    pub next_to_m: f32,
}

impl Default for InstructionConfig {
    fn default() -> Self {
        Self {
            camera: CameraConfig::default(),
            min_pixels: 12,
            slight_turn_deg: 22.5,
            turn_deg: 52.5,
            around_deg: 142.5,
            min_leg_m: 0.8,
            pass_distance_m: 2.0,
            stop_distance_m: 2.0,
            final_window_m: 1.5,
            next_to_m: 1.0,
        }
    }
}

/// Whether `text` names a landmark: a furniture category or a room type of the catalogue
/// (whole words). Instructions on meshes without annotations name none and speak of
/// directions and distances only; `dataset-stats` counts them.
pub fn names_landmark(text: &str) -> bool {
    let words = format!(" {} ", crate::dataset::split_words(text).join(" "));
    let named = |name: &str| words.contains(&format!(" {name} "));
    crate::catalog::CATEGORIES.iter().any(|c| named(c.name))
        || crate::catalog::FURNISHINGS
            .iter()
            .any(|f| named(f.room_type))
}
