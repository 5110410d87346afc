//! Stage 3, realisation: an analysis becomes a plan of clauses (exit, enter, traverse, turn,
//! go straight, pass, stop), each rendered with a template from [`PATTERNS`] and synonyms for
//! verbs and prepositions, then grouped into sentences. Retries with more or less detail keep
//! instructions within [`MIN_WORDS`]..=[`MAX_WORDS`] and distinct from each other.

use std::collections::HashMap;

use rand::Rng;

use super::analysis::Names;
use super::{
    InstructionConfig, ObjectLookup, PATTERNS, PathAnalysis, PatternKind, TurnEvent, TurnKind,
    analyze_path,
};
use crate::motion::Action;
use crate::pose::Pose;
use crate::scene::Scene;
use crate::world::World;

const GO: [&str; 4] = ["walk", "go", "head", "move"];
const PAST: [&str; 3] = ["past", "by", "beyond"];
const STOP: [&str; 3] = ["stop", "wait", "halt"];

fn pick<'a, T, R: Rng + ?Sized>(rng: &mut R, items: &'a [T]) -> &'a T {
    &items[rng.random_range(0..items.len())]
}

fn number_word(n: u32) -> String {
    const W: [&str; 13] = [
        "zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten",
        "eleven", "twelve",
    ];
    W.get(n as usize)
        .map_or_else(|| n.to_string(), |w| w.to_string())
}

/// `phrase` with "a" or "an" in front.
fn indefinite(phrase: &str) -> String {
    let vowel = phrase
        .chars()
        .next()
        .is_some_and(|c| "aeiou".contains(c.to_ascii_lowercase()));
    if vowel {
        format!("an {phrase}")
    } else {
        format!("a {phrase}")
    }
}

/// One generated instruction with what it names.
#[derive(Clone, Debug, PartialEq)]
pub struct GeneratedInstruction {
    /// The text: capitalised sentences ending in periods.
    pub text: String,
    /// Object ids of the landmarks named, in order of first mention.
    pub landmarks: Vec<u32>,
    /// Room ids named, in order of first mention.
    pub rooms: Vec<u32>,
    /// The turn events named, in text order.
    pub turns: Vec<TurnEvent>,
    /// Indices into [`PATTERNS`] of the templates used, in text order.
    pub patterns: Vec<usize>,
}

impl GeneratedInstruction {
    /// Number of words (see [`crate::dataset::split_words`]).
    pub fn word_count(&self) -> usize {
        crate::dataset::split_words(&self.text).len()
    }
}

/// A planned clause.
#[derive(Clone, Debug, PartialEq)]
enum Clause {
    Start(u32),
    Exit(u32),
    Enter(u32),
    EnterPrefix(u32),
    Traverse(u32),
    /// Turn event index, optional landmark to turn at.
    Turn(usize, Option<u32>),
    Straight(f32),
    Pass(u32),
    /// Landmark, final room.
    Stop(Option<u32>, Option<u32>),
}

/// How much detail one instruction gives.
#[derive(Clone, Copy, Debug)]
struct Detail {
    pass: f64,
    straight: f64,
    start: f64,
    enter: f64,
}

impl Detail {
    fn random<R: Rng + ?Sized>(rng: &mut R) -> Self {
        Detail {
            pass: *pick(rng, &[0.2, 0.45, 0.75]),
            straight: *pick(rng, &[0.1, 0.3, 0.5]),
            start: *pick(rng, &[0.0, 0.15, 0.4]),
            enter: *pick(rng, &[0.6, 0.85, 1.0]),
        }
    }
    const FULL: Detail = Detail {
        pass: 1.0,
        straight: 0.8,
        start: 1.0,
        enter: 1.0,
    };
    const SPARSE: Detail = Detail {
        pass: 0.1,
        straight: 0.0,
        start: 0.0,
        enter: 0.5,
    };
}

/// Builds the clause plan of one instruction.
fn plan<R: Rng + ?Sized>(scene: &Scene, an: &PathAnalysis, d: Detail, rng: &mut R) -> Vec<Clause> {
    // Events in path order: (pose index, order within the index, event).
    #[derive(Clone, Copy)]
    enum Ev {
        Turn(usize),
        Room(usize),
        Pass(u32),
    }
    let mut evs: Vec<(usize, u8, Ev)> = Vec::new();
    for (i, t) in an.turns.iter().enumerate() {
        evs.push((t.start, 0, Ev::Turn(i)));
    }
    for k in 1..an.visits.len() {
        evs.push((an.visits[k].first, 1, Ev::Room(k)));
    }
    // Landmarks right where a left / right turn happens may become "turn left at the X".
    let mut turn_at: HashMap<usize, u32> = HashMap::new();
    let mut used_at: Vec<u32> = Vec::new();
    let obj_room = |o: u32| scene.objects[o as usize].room;
    for &o in &an.passed {
        let s = an.sighting(o).expect("passed landmarks are sighted");
        let turn = an.turns.iter().position(|t| {
            matches!(t.kind, TurnKind::Left | TurnKind::Right)
                && s.closest_pose + 3 >= t.start
                && s.closest_pose <= t.end + 3
                && s.first_seen <= t.start
                && (obj_room(o).is_none() || obj_room(o) == an.room_per_pose[t.start])
        });
        match turn {
            Some(t) if !turn_at.contains_key(&t) && rng.random_bool(0.5) => {
                turn_at.insert(t, o);
                used_at.push(o);
            }
            _ => evs.push((s.closest_pose, 2, Ev::Pass(o))),
        }
    }
    evs.sort_by_key(|e| (e.0, e.1));

    let mut out: Vec<Clause> = Vec::new();
    let start_room = an.start_room();
    let moves_rooms = an.visits.len() > 1;
    if let Some(r) = start_room {
        let p_start = if moves_rooms { d.start * 0.4 } else { d.start };
        if rng.random_bool(p_start.clamp(0.0, 1.0)) {
            out.push(Clause::Start(r));
        }
    }
    let first_is_turn = matches!(evs.first(), Some((_, _, Ev::Turn(_))));
    if !first_is_turn && an.initial_leg_m >= 2.5 && rng.random_bool(d.straight) {
        out.push(Clause::Straight(an.initial_leg_m));
    }
    let last_visit = an.visits.len().saturating_sub(1);
    let mut skip_enter_of: Option<usize> = None;
    for (idx, &(_, _, ev)) in evs.iter().enumerate() {
        match ev {
            Ev::Turn(i) => {
                let slight = matches!(
                    an.turns[i].kind,
                    TurnKind::SlightLeft | TurnKind::SlightRight
                );
                if slight && !turn_at.contains_key(&i) && rng.random_bool(0.35) {
                    continue;
                }
                out.push(Clause::Turn(i, turn_at.get(&i).copied()));
                let leg = an.turns[i].leg_after_m;
                let next_is_turn = matches!(evs.get(idx + 1), Some((_, _, Ev::Turn(_))));
                if leg >= 2.5 && !next_is_turn && rng.random_bool(d.straight) {
                    out.push(Clause::Straight(leg));
                }
            }
            Ev::Room(k) => {
                let from = an.visits[k - 1].room;
                let to = an.visits[k].room;
                if k == 1 && Some(from) == start_room {
                    let after_start = matches!(out.last(), Some(Clause::Start(_)));
                    if !after_start || rng.random_bool(0.3) {
                        if after_start {
                            out.pop();
                        }
                        out.push(Clause::Exit(from));
                    }
                }
                if skip_enter_of == Some(k) {
                    continue;
                }
                // A room crossed without anything happening in it.
                let quiet = k < last_visit
                    && !evs.iter().any(|&(i, _, e)| {
                        !matches!(e, Ev::Room(_))
                            && i >= an.visits[k].first
                            && i <= an.visits[k].last
                    });
                if quiet && rng.random_bool(0.6) {
                    out.push(Clause::Traverse(to));
                    skip_enter_of = Some(k + 1).filter(|_| rng.random_bool(0.5));
                } else if k == last_visit || rng.random_bool(d.enter) {
                    out.push(Clause::Enter(to));
                }
            }
            Ev::Pass(o) => {
                if rng.random_bool(d.pass) {
                    out.push(Clause::Pass(o));
                }
            }
        }
    }
    let lm = an
        .stop_landmark
        .filter(|o| !used_at.contains(o) && rng.random_bool(0.9));
    out.push(Clause::Stop(lm, an.final_room));

    // Some entries become sentence-initial "once in the ..." prefixes.
    for i in 0..out.len().saturating_sub(1) {
        if let Clause::Enter(r) = out[i] {
            let next_ok = match &out[i + 1] {
                Clause::Turn(..) | Clause::Pass(_) | Clause::Straight(_) => true,
                Clause::Stop(l, _) => l.is_some(),
                _ => false,
            };
            if next_ok && rng.random_bool(0.3) {
                out[i] = Clause::EnterPrefix(r);
            }
        }
    }
    out
}

/// A rendered clause: its text and whether it is a sentence-initial prefix.
struct Piece {
    text: String,
    prefix: bool,
}

/// Renders clauses, collecting what they name.
struct Realiser<'a> {
    scene: &'a Scene,
    an: &'a PathAnalysis,
    cfg: &'a InstructionConfig,
    names: &'a Names,
    path_rooms: Vec<u32>,
    landmarks: Vec<u32>,
    rooms: Vec<u32>,
    turns: Vec<TurnEvent>,
    patterns: Vec<usize>,
    /// The room named last.
    last_room: Option<u32>,
    /// The motion verb used last.
    last_go: &'static str,
}

impl Realiser<'_> {
    fn name_room(&mut self, r: u32) -> String {
        self.last_room = Some(r);
        if !self.rooms.contains(&r) {
            self.rooms.push(r);
        }
        self.scene.rooms[r as usize].room_type.clone()
    }

    fn name_object<R: Rng + ?Sized>(&mut self, o: u32, rng: &mut R) -> String {
        let mut opts = self.names.options(self.scene, o, &self.path_rooms);
        // "Once in the kitchen, stop by the fridge in the kitchen": say the room once.
        if opts.iter().any(|x| x.1.is_none() || x.1 != self.last_room) {
            opts.retain(|x| x.1.is_none() || x.1 != self.last_room);
        }
        // Prefer the short names: qualified ones are drawn less often.
        let (name, room) = if opts.len() > 1 && rng.random_bool(0.7) {
            let plain: Vec<_> = opts.iter().filter(|o| o.1.is_none()).collect();
            if plain.is_empty() {
                pick(rng, &opts).clone()
            } else {
                (*pick(rng, &plain)).clone()
            }
        } else {
            pick(rng, &opts).clone()
        };
        if let Some(r) = room {
            self.name_room(r);
        }
        if !self.landmarks.contains(&o) {
            self.landmarks.push(o);
        }
        name
    }

    /// Fills a template drawn from `kinds`.
    fn fill<R: Rng + ?Sized>(
        &mut self,
        kinds: &[PatternKind],
        room: Option<u32>,
        object: Option<u32>,
        dir: Option<&str>,
        n: Option<u32>,
        rng: &mut R,
    ) -> String {
        let mut cands: Vec<usize> = (0..PATTERNS.len())
            .filter(|&i| kinds.contains(&PATTERNS[i].kind))
            .collect();
        // No template twice in a row ("continue into the kitchen, continue into the ...").
        if cands.len() > 1
            && let Some(last) = self.patterns.last()
        {
            cands.retain(|c| c != last);
        }
        let pi = *pick(rng, &cands);
        self.patterns.push(pi);
        let t = PATTERNS[pi].template;
        let mut out = String::new();
        let mut rest = t;
        while let Some(open) = rest.find('{') {
            out.push_str(&rest[..open]);
            let close = open + rest[open..].find('}').expect("templates close their slots");
            let slot = &rest[open + 1..close];
            let text = match slot {
                "go" => {
                    let verbs: Vec<&'static str> =
                        GO.iter().copied().filter(|v| *v != self.last_go).collect();
                    self.last_go = *pick(rng, &verbs);
                    self.last_go.to_string()
                }
                "past" => pick(rng, &PAST).to_string(),
                "stop" => pick(rng, &STOP).to_string(),
                "room" => self.name_room(room.expect("room slot")),
                "lm" => self.name_object(object.expect("landmark slot"), rng),
                "a_lm" => indefinite(&self.name_object(object.expect("landmark slot"), rng)),
                "dir" => dir.expect("direction slot").to_string(),
                "n" => number_word(n.expect("number slot")),
                other => panic!("unknown slot {other}"),
            };
            out.push_str(&text);
            rest = &rest[close + 1..];
        }
        out.push_str(rest);
        out
    }

    fn render<R: Rng + ?Sized>(&mut self, c: &Clause, rng: &mut R) -> Piece {
        use PatternKind as K;
        let normal = |text| Piece {
            text,
            prefix: false,
        };
        match *c {
            Clause::Start(r) => Piece {
                text: self.fill(&[K::Start], Some(r), None, None, None, rng),
                prefix: true,
            },
            Clause::EnterPrefix(r) => Piece {
                text: self.fill(&[K::EnterPrefix], Some(r), None, None, None, rng),
                prefix: true,
            },
            Clause::Exit(r) => normal(self.fill(&[K::Exit], Some(r), None, None, None, rng)),
            Clause::Enter(r) => normal(self.fill(&[K::Enter], Some(r), None, None, None, rng)),
            Clause::Traverse(r) => {
                let hall = self.scene.rooms[r as usize].room_type.contains("hallway");
                let kinds: &[K] = if hall {
                    &[K::Traverse, K::TraverseHall]
                } else {
                    &[K::Traverse]
                };
                normal(self.fill(kinds, Some(r), None, None, None, rng))
            }
            Clause::Turn(i, at) => {
                let ev = self.an.turns[i].clone();
                let dir = ev.kind.direction_word();
                self.turns.push(ev.clone());
                let text = match ev.kind {
                    TurnKind::Around => self.fill(&[K::TurnAround], None, None, None, None, rng),
                    TurnKind::SlightLeft | TurnKind::SlightRight => {
                        self.fill(&[K::SlightTurn], None, None, dir, None, rng)
                    }
                    TurnKind::Left | TurnKind::Right => match at {
                        Some(o) => self.fill(&[K::TurnAt], None, Some(o), dir, None, rng),
                        None => self.fill(&[K::Turn], None, None, dir, None, rng),
                    },
                };
                normal(text)
            }
            Clause::Straight(m) => {
                let text = if m < 1.5 {
                    self.fill(&[K::StraightShort], None, None, None, None, rng)
                } else if m >= 2.5 && rng.random_bool(0.3) {
                    let n = m.round().max(2.0) as u32;
                    self.fill(&[K::StraightDist], None, None, None, Some(n), rng)
                } else {
                    self.fill(&[K::Straight], None, None, None, None, rng)
                };
                normal(text)
            }
            Clause::Pass(o) => {
                let kinds: &[K] = if rng.random_bool(0.1) {
                    &[K::PassSee]
                } else {
                    &[K::Pass]
                };
                normal(self.fill(kinds, None, Some(o), None, None, rng))
            }
            Clause::Stop(lm, room) => {
                // "Enter the kitchen and stop in the kitchen": once the final room has been
                // named, just stop.
                let just_entered = room.is_some_and(|r| self.rooms.contains(&r));
                let text = match (lm, room) {
                    (Some(o), _) => {
                        let kinds: &[K] = if self.an.stop_distance_m <= self.cfg.next_to_m {
                            &[K::StopNext, K::StopNear]
                        } else {
                            &[K::StopNear]
                        };
                        self.fill(kinds, None, Some(o), None, None, rng)
                    }
                    (None, Some(r)) if !just_entered => {
                        self.fill(&[K::StopRoom], Some(r), None, None, None, rng)
                    }
                    _ => self.fill(&[K::StopPlain], None, None, None, None, rng),
                };
                normal(text)
            }
        }
    }
}

fn capitalise(s: &str) -> String {
    let mut c = s.chars();
    match c.next() {
        Some(f) => f.to_uppercase().chain(c).collect(),
        None => String::new(),
    }
}

/// Groups pieces into sentences of one to three clauses.
fn assemble<R: Rng + ?Sized>(pieces: &[Piece], rng: &mut R) -> String {
    let mut sentences: Vec<String> = Vec::new();
    let mut i = 0;
    while i < pieces.len() {
        let mut prefix = None;
        if pieces[i].prefix {
            prefix = Some(pieces[i].text.clone());
            i += 1;
        }
        let want = match rng.random_range(0..100) {
            0..40 => 1,
            40..85 => 2,
            _ => 3,
        };
        let mut group: Vec<&str> = Vec::new();
        while i < pieces.len() && !pieces[i].prefix && group.len() < want {
            group.push(&pieces[i].text);
            i += 1;
        }
        let mut body = String::new();
        for (k, g) in group.iter().enumerate() {
            if k > 0 {
                let last = k + 1 == group.len();
                let conj = if !last {
                    ", "
                } else if g.contains(" and ") || group.len() == 3 {
                    *pick(rng, &[", then ", " and then ", ", and then "])
                } else {
                    *pick(rng, &[" and ", " and ", ", then ", " and then "])
                };
                body.push_str(conj);
            }
            body.push_str(g);
        }
        let sentence = match (prefix, body.is_empty()) {
            (Some(p), false) => format!("{p}, {body}"),
            (Some(p), true) => p,
            (None, _) => body,
        };
        if !sentence.is_empty() {
            sentences.push(format!("{}.", capitalise(&sentence)));
        }
    }
    sentences.join(" ")
}

/// Generates up to `n` instructions for the path with the default [`InstructionConfig`]
/// (see [`generate_instructions_with`]).
pub fn generate_instructions(
    world: &World,
    poses: &[Pose],
    actions: &[Action],
    rng: &mut impl Rng,
    n: usize,
) -> Vec<GeneratedInstruction> {
    let lookup = ObjectLookup::new(&world.scene);
    let analysis = analyze_path(
        world,
        &lookup,
        poses,
        actions,
        &InstructionConfig::default(),
    );
    generate_from_analysis(world, &analysis, &InstructionConfig::default(), rng, n)
}

/// Analyses the path (see [`analyze_path`]) and generates `n` instructions for it.
pub fn generate_instructions_with(
    world: &World,
    lookup: &ObjectLookup,
    poses: &[Pose],
    actions: &[Action],
    cfg: &InstructionConfig,
    rng: &mut impl Rng,
    n: usize,
) -> Vec<GeneratedInstruction> {
    let analysis = analyze_path(world, lookup, poses, actions, cfg);
    generate_from_analysis(world, &analysis, cfg, rng, n)
}

/// Most words an instruction should have (R2R's mean is about 29).
pub const MAX_WORDS: usize = 80;
/// Fewest words an instruction should have.
pub const MIN_WORDS: usize = 8;

/// Generates `n` instructions from an analysis, each differing from the others where the
/// path allows it and between [`MIN_WORDS`] and [`MAX_WORDS`] words where it can be.
pub fn generate_from_analysis(
    world: &World,
    analysis: &PathAnalysis,
    cfg: &InstructionConfig,
    rng: &mut impl Rng,
    n: usize,
) -> Vec<GeneratedInstruction> {
    let scene = &world.scene;
    let names = Names::new(scene);
    let path_rooms = analysis.rooms_on_path();
    let mut out: Vec<GeneratedInstruction> = Vec::new();
    for _ in 0..n {
        let mut best: Option<GeneratedInstruction> = None;
        let mut detail = Detail::random(rng);
        for _attempt in 0..8 {
            let clauses = plan(scene, analysis, detail, rng);
            let mut r = Realiser {
                scene,
                an: analysis,
                cfg,
                names: &names,
                path_rooms: path_rooms.clone(),
                landmarks: Vec::new(),
                rooms: Vec::new(),
                turns: Vec::new(),
                patterns: Vec::new(),
                last_room: None,
                last_go: "",
            };
            let mut pieces = Vec::new();
            for c in &clauses {
                pieces.push(r.render(c, rng));
            }
            let g = GeneratedInstruction {
                text: assemble(&pieces, rng),
                landmarks: r.landmarks,
                rooms: r.rooms,
                turns: r.turns,
                patterns: r.patterns,
            };
            let words = g.word_count();
            let fresh = !out.iter().any(|o| o.text == g.text);
            let fits = (MIN_WORDS..=MAX_WORDS).contains(&words);
            let better = match &best {
                None => true,
                Some(b) => {
                    let bw = b.word_count();
                    let b_fits = (MIN_WORDS..=MAX_WORDS).contains(&bw);
                    let b_fresh = !out.iter().any(|o| o.text == b.text);
                    (fits, fresh) > (b_fits, b_fresh)
                }
            };
            if better {
                best = Some(g);
            }
            if fits && fresh {
                break;
            }
            detail = if words < MIN_WORDS {
                Detail::FULL
            } else if words > MAX_WORDS {
                Detail::SPARSE
            } else {
                Detail::random(rng)
            };
        }
        out.extend(best);
    }
    out
}
