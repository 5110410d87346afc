//! The template table: every clause template the realiser draws from, by the kind of clause it
//! realises. Kept alone so that wording changes touch this file only.

/// The segment type a [`Pattern`] realises.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum PatternKind {
    /// Sentence-initial "starting in the `<room>`," (prefix).
    Start,
    /// Leaving the start room.
    Exit,
    /// Entering a room.
    Enter,
    /// Sentence-initial "once in the `<room>`," (prefix).
    EnterPrefix,
    /// Passing through a room without stopping.
    Traverse,
    /// Passing through a hallway.
    TraverseHall,
    /// A left or right turn.
    Turn,
    /// A left or right turn at a landmark.
    TurnAt,
    /// A slight turn.
    SlightTurn,
    /// Turning around.
    TurnAround,
    /// Going straight.
    Straight,
    /// Going straight for a number of metres.
    StraightDist,
    /// A few steps forward.
    StraightShort,
    /// Passing a landmark (definite).
    Pass,
    /// Passing a landmark (indefinite, "you will pass a ...").
    PassSee,
    /// Stopping close to the stop landmark.
    StopNext,
    /// Stopping at / near the stop landmark.
    StopNear,
    /// Stopping in the final room.
    StopRoom,
    /// Stopping, no landmark.
    StopPlain,
}

/// One clause template. Slots: `{go}` (walk / go / head / move), `{past}` (past / by /
/// beyond), `{stop}` (stop / wait / halt), `{room}` (a room type), `{lm}` (a landmark's name,
/// after "the"), `{a_lm}` (a landmark with "a" / "an"), `{dir}` (left / right), `{n}` (a number
/// word).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Pattern {
    /// What it realises.
    pub kind: PatternKind,
    /// The template, lower case, without final punctuation.
    pub template: &'static str,
}

const fn p(kind: PatternKind, template: &'static str) -> Pattern {
    Pattern { kind, template }
}

/// Every clause template the realiser draws from.
pub const PATTERNS: &[Pattern] = {
    use PatternKind::*;
    &[
        p(Start, "starting in the {room}"),
        p(Start, "from the {room}"),
        p(Start, "beginning in the {room}"),
        p(Exit, "{go} out of the {room}"),
        p(Exit, "exit the {room}"),
        p(Exit, "leave the {room}"),
        p(Exit, "{go} out of the {room} through the doorway"),
        p(Exit, "exit the {room} through the doorway"),
        p(Enter, "enter the {room}"),
        p(Enter, "{go} into the {room}"),
        p(Enter, "{go} through the doorway into the {room}"),
        p(Enter, "continue into the {room}"),
        p(Enter, "step into the {room}"),
        p(EnterPrefix, "once in the {room}"),
        p(EnterPrefix, "once you are in the {room}"),
        p(EnterPrefix, "when you reach the {room}"),
        p(EnterPrefix, "after entering the {room}"),
        p(Traverse, "{go} through the {room}"),
        p(Traverse, "cross the {room}"),
        p(Traverse, "{go} across the {room}"),
        p(TraverseHall, "{go} down the {room}"),
        p(TraverseHall, "{go} along the {room}"),
        p(Turn, "turn {dir}"),
        p(Turn, "make a {dir}"),
        p(Turn, "take a {dir}"),
        p(Turn, "turn to the {dir}"),
        p(Turn, "make a {dir} turn"),
        p(TurnAt, "turn {dir} at the {lm}"),
        p(TurnAt, "make a {dir} at the {lm}"),
        p(SlightTurn, "bear {dir}"),
        p(SlightTurn, "veer slightly {dir}"),
        p(SlightTurn, "turn slightly {dir}"),
        p(SlightTurn, "make a slight {dir}"),
        p(TurnAround, "turn around"),
        p(TurnAround, "turn all the way around"),
        p(TurnAround, "turn around to face the other way"),
        p(Straight, "{go} straight"),
        p(Straight, "continue straight"),
        p(Straight, "keep going straight"),
        p(Straight, "{go} forward"),
        p(Straight, "{go} straight ahead"),
        p(StraightDist, "{go} straight for about {n} meters"),
        p(StraightDist, "continue forward about {n} meters"),
        p(StraightShort, "{go} forward a few steps"),
        p(StraightShort, "take a few steps forward"),
        p(Pass, "{go} {past} the {lm}"),
        p(Pass, "continue {past} the {lm}"),
        p(Pass, "pass the {lm}"),
        p(Pass, "keep going {past} the {lm}"),
        p(Pass, "{go} toward the {lm}"),
        p(PassSee, "you will pass {a_lm}"),
        p(StopNext, "{stop} next to the {lm}"),
        p(StopNext, "{stop} beside the {lm}"),
        p(StopNext, "{stop} by the {lm}"),
        p(StopNear, "{stop} near the {lm}"),
        p(StopNear, "{stop} in front of the {lm}"),
        p(StopNear, "{stop} when you reach the {lm}"),
        p(StopNear, "{stop} once you get to the {lm}"),
        p(StopNear, "{go} to the {lm} and {stop}"),
        p(StopNear, "{stop} when you see {a_lm}"),
        p(StopRoom, "{stop} in the {room}"),
        p(StopRoom, "{stop} once you are in the {room}"),
        p(StopRoom, "{stop} inside the {room}"),
        p(StopPlain, "{stop} there"),
        p(StopPlain, "{stop}"),
    ]
};
