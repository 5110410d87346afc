//! The furniture catalogue of the procedural apartments: categories with size ranges and
//! box-composite builders, the named colours instructions can refer to, and which categories
//! each room type may (and must) contain.
//!
//! Geometry is built in an object-local frame: `x` across the front in `[-w/2, w/2]`, `y` up
//! from the floor in `[0, h]`, `z` from the back (`-d/2`, against a wall) to the front (`d/2`,
//! facing into the room). Every part stays inside that box so the placement footprint is an
//! exact bound of the geometry. Parts are boxes or regular 6/8-sided vertical prisms whose
//! corner tables are constants (no `sin`/`cos`, whose last bits differ between libms).

use glam::Vec3;

/// A colour with a name that instructions can use.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NamedColor {
    /// Lower-case English name.
    pub name: &'static str,
    /// Linear-space RGB.
    pub linear: [f32; 3],
}

/// The named colours, in a fixed order (material order in scenes follows first use, not this).
pub const COLORS: [NamedColor; 12] = [
    NamedColor {
        name: "red",
        linear: [0.55, 0.04, 0.03],
    },
    NamedColor {
        name: "green",
        linear: [0.06, 0.32, 0.06],
    },
    NamedColor {
        name: "blue",
        linear: [0.04, 0.10, 0.50],
    },
    NamedColor {
        name: "yellow",
        linear: [0.75, 0.60, 0.05],
    },
    NamedColor {
        name: "white",
        linear: [0.80, 0.80, 0.78],
    },
    NamedColor {
        name: "black",
        linear: [0.025, 0.025, 0.028],
    },
    NamedColor {
        name: "brown",
        linear: [0.22, 0.10, 0.04],
    },
    NamedColor {
        name: "grey",
        linear: [0.25, 0.25, 0.26],
    },
    NamedColor {
        name: "orange",
        linear: [0.80, 0.25, 0.03],
    },
    NamedColor {
        name: "purple",
        linear: [0.25, 0.05, 0.40],
    },
    NamedColor {
        name: "pink",
        linear: [0.80, 0.30, 0.40],
    },
    NamedColor {
        name: "beige",
        linear: [0.60, 0.50, 0.34],
    },
];

/// The colour called `name`, if there is one.
pub fn color(name: &str) -> Option<&'static NamedColor> {
    COLORS.iter().find(|c| c.name == name)
}

/// Which colour a part takes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Tint {
    /// The object's own colour (the one its annotation names).
    Primary,
    /// A fixed named colour (legs, mattresses, screens...).
    Fixed(&'static str),
}

/// The shape of one part, in the object-local frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shape {
    /// An axis-aligned box.
    Box {
        /// Minimum corner.
        min: Vec3,
        /// Maximum corner.
        max: Vec3,
        /// Omit the top face (it is always covered, e.g. a leg under a table top).
        open_top: bool,
    },
    /// A regular vertical prism around a vertical axis.
    Prism {
        /// Axis position `[x, z]`.
        center: [f32; 2],
        /// Circumradius.
        radius: f32,
        /// Bottom height.
        y0: f32,
        /// Top height.
        y1: f32,
        /// 6 or 8 (anything else is treated as 8).
        sides: u8,
    },
}

/// One coloured part of an object.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Part {
    /// Geometry.
    pub shape: Shape,
    /// Colour.
    pub tint: Tint,
}

/// Unit-circumradius hexagon corners `[x, z]`, counter-clockwise seen from above.
pub const HEXAGON: [[f32; 2]; 6] = [
    [1.0, 0.0],
    [0.5, -0.866_025_4],
    [-0.5, -0.866_025_4],
    [-1.0, 0.0],
    [-0.5, 0.866_025_4],
    [0.5, 0.866_025_4],
];

/// Unit-circumradius octagon corners `[x, z]`, counter-clockwise seen from above.
pub const OCTAGON: [[f32; 2]; 8] = [
    [0.923_879_5, 0.382_683_4],
    [0.923_879_5, -0.382_683_4],
    [0.382_683_4, -0.923_879_5],
    [-0.382_683_4, -0.923_879_5],
    [-0.923_879_5, -0.382_683_4],
    [-0.923_879_5, 0.382_683_4],
    [-0.382_683_4, 0.923_879_5],
    [0.382_683_4, 0.923_879_5],
];

/// Where in a room a category goes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Placement {
    /// Back to a wall, facing into the room.
    AgainstWall,
    /// In the open, with free space all around.
    Freestanding,
}

/// Object dimensions: width across the front, depth front-to-back, height.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Dims {
    /// Width (local x).
    pub w: f32,
    /// Depth (local z).
    pub d: f32,
    /// Height (local y).
    pub h: f32,
}

/// A furniture category.
#[derive(Clone, Copy, Debug)]
pub struct Category {
    /// Lower-case English name ("dining table").
    pub name: &'static str,
    /// Width range (metres, across the front).
    pub width: (f32, f32),
    /// Depth range (metres, front to back).
    pub depth: (f32, f32),
    /// Height range (metres).
    pub height: (f32, f32),
    /// Colours it comes in (names from [`COLORS`]).
    pub colors: &'static [&'static str],
    /// Where it goes.
    pub placement: Placement,
    /// Small enough to stand against a hallway wall.
    pub small: bool,
    build: fn(Dims) -> Vec<Part>,
}

impl Category {
    /// The parts of an instance with dimensions `d` (clamped to the category's ranges).
    pub fn build(&self, d: Dims) -> Vec<Part> {
        let d = Dims {
            w: d.w.clamp(self.width.0, self.width.1),
            d: d.d.clamp(self.depth.0, self.depth.1),
            h: d.h.clamp(self.height.0, self.height.1),
        };
        (self.build)(d)
    }
}

fn bx(min: [f32; 3], max: [f32; 3], tint: Tint) -> Part {
    Part {
        shape: Shape::Box {
            min: Vec3::from(min),
            max: Vec3::from(max),
            open_top: false,
        },
        tint,
    }
}

/// A box whose top is hidden under something else.
fn leg(min: [f32; 3], max: [f32; 3], tint: Tint) -> Part {
    Part {
        shape: Shape::Box {
            min: Vec3::from(min),
            max: Vec3::from(max),
            open_top: true,
        },
        tint,
    }
}

fn prism(center: [f32; 2], radius: f32, y0: f32, y1: f32, sides: u8, tint: Tint) -> Part {
    Part {
        shape: Shape::Prism {
            center,
            radius,
            y0,
            y1,
            sides,
        },
        tint,
    }
}

const P: Tint = Tint::Primary;
const WOOD: Tint = Tint::Fixed("brown");
const METAL: Tint = Tint::Fixed("grey");
const DARK: Tint = Tint::Fixed("black");
const LINEN: Tint = Tint::Fixed("white");

/// Four square legs of side `s` at the corners of the `w` x `d` footprint, up to `top`.
fn four_legs(w: f32, d: f32, s: f32, top: f32, tint: Tint) -> [Part; 4] {
    let (x, z) = (w / 2.0, d / 2.0);
    [
        leg([-x, 0.0, -z], [-x + s, top, -z + s], tint),
        leg([x - s, 0.0, -z], [x, top, -z + s], tint),
        leg([-x, 0.0, z - s], [-x + s, top, z], tint),
        leg([x - s, 0.0, z - s], [x, top, z], tint),
    ]
}

/// A table: top slab of thickness `t` on four legs.
fn table(d: Dims, t: f32, leg_s: f32, legs: Tint) -> Vec<Part> {
    let (x, z) = (d.w / 2.0, d.d / 2.0);
    let mut v = vec![bx([-x, d.h - t, -z], [x, d.h, z], P)];
    let (li, lz) = (x - 0.04, z - 0.04);
    v.extend(four_legs(li * 2.0, lz * 2.0, leg_s, d.h - t, legs));
    v
}

/// A cabinet body on a plinth with a handle per door; `doors` handles across the front.
fn cabinet_body(d: Dims, doors: u32, handle_y: f32) -> Vec<Part> {
    let (x, z) = (d.w / 2.0, d.d / 2.0);
    let mut v = vec![
        bx([-x + 0.03, 0.0, -z], [x - 0.03, 0.08, z - 0.04], DARK),
        bx([-x, 0.08, -z], [x, d.h, z - 0.02], P),
    ];
    let n = doors.max(1);
    for i in 0..n {
        let cx = -x + d.w * (i as f32 + 0.5) / n as f32;
        let off = if n == 1 { x * 0.6 } else { 0.0 };
        let hx = (cx + off).clamp(-x + 0.05, x - 0.05);
        v.push(bx(
            [hx - 0.015, handle_y - 0.06, z - 0.02],
            [hx + 0.015, handle_y + 0.06, z],
            METAL,
        ));
    }
    v
}

fn build_bed(d: Dims) -> Vec<Part> {
    let (x, z) = (d.w / 2.0, d.d / 2.0);
    vec![
        bx([-x, 0.0, -z + 0.06], [x, 0.32, z], P),
        bx(
            [-x + 0.03, 0.32, -z + 0.07],
            [x - 0.03, 0.52, z - 0.03],
            LINEN,
        ),
        bx([-x, 0.0, -z], [x, d.h, -z + 0.06], P),
        bx(
            [-x + 0.1, 0.52, -z + 0.1],
            [x - 0.1, 0.62, -z + 0.45],
            LINEN,
        ),
    ]
}

fn build_nightstand(d: Dims) -> Vec<Part> {
    let (x, z) = (d.w / 2.0, d.d / 2.0);
    let mut v = vec![bx([-x, 0.1, -z], [x, d.h, z - 0.01], P)];
    v.extend(four_legs(d.w, d.d - 0.01, 0.04, 0.1, WOOD).map(|mut p| {
        if let Shape::Box { min, max, .. } = &mut p.shape {
            min.z -= 0.005;
            max.z -= 0.005;
        }
        p
    }));
    v.push(bx(
        [-0.05, d.h * 0.7, z - 0.01],
        [0.05, d.h * 0.7 + 0.03, z],
        METAL,
    ));
    v
}

fn build_wardrobe(d: Dims) -> Vec<Part> {
    cabinet_body(d, 2, d.h * 0.55)
}

fn build_dresser(d: Dims) -> Vec<Part> {
    let (x, z) = (d.w / 2.0, d.d / 2.0);
    let mut v = vec![bx([-x, 0.06, -z], [x, d.h, z - 0.02], P)];
    v.extend(four_legs(d.w, d.d - 0.02, 0.05, 0.06, WOOD).map(|mut p| {
        if let Shape::Box { min, max, .. } = &mut p.shape {
            min.z -= 0.01;
            max.z -= 0.01;
        }
        p
    }));
    for i in 0..3 {
        let y = 0.06 + (d.h - 0.06) * (i as f32 + 0.5) / 3.0;
        v.push(bx(
            [-0.12, y - 0.015, z - 0.02],
            [0.12, y + 0.015, z],
            METAL,
        ));
    }
    v
}

fn build_sofa(d: Dims) -> Vec<Part> {
    let (x, z) = (d.w / 2.0, d.d / 2.0);
    let arm = 0.16;
    let mut v = vec![
        bx([-x + arm, 0.1, -z + 0.2], [x - arm, 0.45, z], P),
        bx([-x + arm, 0.1, -z], [x - arm, d.h, -z + 0.2], P),
        bx([-x, 0.1, -z], [-x + arm, 0.62, z], P),
        bx([x - arm, 0.1, -z], [x, 0.62, z], P),
    ];
    v.extend(four_legs(d.w - 0.04, d.d - 0.04, 0.05, 0.1, DARK));
    v
}

fn build_armchair(d: Dims) -> Vec<Part> {
    build_sofa(d)
}

fn build_coffee_table(d: Dims) -> Vec<Part> {
    table(d, 0.05, 0.05, WOOD)
}

fn build_tv_stand(d: Dims) -> Vec<Part> {
    cabinet_body(d, 2, d.h * 0.5)
}

fn build_television(d: Dims) -> Vec<Part> {
    let (x, z) = (d.w / 2.0, d.d / 2.0);
    vec![
        bx([-0.2, 0.0, -z], [0.2, 0.03, z], DARK),
        bx([-0.03, 0.03, -0.03], [0.03, 0.75, 0.03], DARK),
        bx([-x, 0.75, -0.04], [x, d.h, 0.04], P),
    ]
}

fn build_bookshelf(d: Dims) -> Vec<Part> {
    let (x, z) = (d.w / 2.0, d.d / 2.0);
    let t = 0.03;
    let mut v = vec![
        bx([-x, 0.0, -z], [-x + t, d.h, z], P),
        bx([x - t, 0.0, -z], [x, d.h, z], P),
        bx([-x + t, 0.0, -z], [x - t, d.h, -z + 0.02], P),
    ];
    let shelves = 5;
    for i in 0..shelves {
        let y = (d.h - t) * i as f32 / (shelves - 1) as f32;
        v.push(bx([-x + t, y, -z + 0.02], [x - t, y + t, z], P));
        // A row of books on every shelf but the top.
        if i + 1 < shelves {
            let tint = [
                Tint::Fixed("red"),
                Tint::Fixed("blue"),
                Tint::Fixed("green"),
            ][i % 3];
            let hb = ((d.h - t) / (shelves - 1) as f32 - t) * 0.75;
            v.push(bx(
                [-x + t + 0.02, y + t, -z + 0.04],
                [x * 0.3, y + t + hb, z - 0.05],
                tint,
            ));
        }
    }
    v
}

fn build_dining_table(d: Dims) -> Vec<Part> {
    table(d, 0.04, 0.06, P)
}

fn build_chair(d: Dims) -> Vec<Part> {
    let (x, z) = (d.w / 2.0, d.d / 2.0);
    let seat = 0.45;
    let mut v = vec![
        bx([-x, seat - 0.05, -z], [x, seat, z], P),
        bx([-x, seat, -z], [x, d.h, -z + 0.05], P),
    ];
    v.extend(four_legs(d.w, d.d, 0.04, seat - 0.05, P));
    v
}

fn build_desk(d: Dims) -> Vec<Part> {
    let (x, z) = (d.w / 2.0, d.d / 2.0);
    vec![
        bx([-x, d.h - 0.04, -z], [x, d.h, z], P),
        leg([-x, 0.0, -z], [-x + 0.04, d.h - 0.04, z], P),
        leg([x - 0.04, 0.0, -z], [x, d.h - 0.04, z], P),
        leg([x - 0.44, 0.0, -z], [x - 0.04, d.h - 0.04, z - 0.05], P),
        bx(
            [x - 0.26, d.h - 0.3, z - 0.05],
            [x - 0.22, d.h - 0.27, z],
            METAL,
        ),
    ]
}

fn build_office_chair(d: Dims) -> Vec<Part> {
    let (x, z) = (d.w / 2.0, d.d / 2.0);
    vec![
        bx([-x, 0.0, -0.04], [x, 0.05, 0.04], DARK),
        bx([-0.04, 0.0, -z], [0.04, 0.05, z], DARK),
        prism([0.0, 0.0], 0.04, 0.05, 0.42, 6, METAL),
        bx([-x + 0.04, 0.42, -z + 0.04], [x - 0.04, 0.5, z - 0.02], P),
        bx([-x + 0.06, 0.5, -z + 0.04], [x - 0.06, d.h, -z + 0.1], P),
    ]
}

fn build_cabinet(d: Dims) -> Vec<Part> {
    let doors = if d.w > 0.7 { 2 } else { 1 };
    cabinet_body(d, doors, d.h * 0.75)
}

fn build_plant(d: Dims) -> Vec<Part> {
    let r = d.w.min(d.d) / 2.0;
    let pot_h = (d.h * 0.3).min(0.4);
    vec![
        prism([0.0, 0.0], r * 0.6, 0.0, pot_h, 8, Tint::Fixed("orange")),
        prism([0.0, 0.0], r, pot_h, pot_h + (d.h - pot_h) * 0.6, 8, P),
        prism([0.0, 0.0], r * 0.6, pot_h + (d.h - pot_h) * 0.6, d.h, 8, P),
    ]
}

fn build_floor_lamp(d: Dims) -> Vec<Part> {
    let r = d.w.min(d.d) / 2.0;
    vec![
        prism([0.0, 0.0], r * 0.6, 0.0, 0.03, 8, DARK),
        bx([-0.015, 0.03, -0.015], [0.015, d.h - 0.35, 0.015], METAL),
        prism([0.0, 0.0], r, d.h - 0.35, d.h, 8, P),
    ]
}

fn build_fridge(d: Dims) -> Vec<Part> {
    let (x, z) = (d.w / 2.0, d.d / 2.0);
    let split = d.h * 0.62;
    vec![
        bx([-x, 0.0, -z], [x, split - 0.01, z - 0.03], P),
        bx([-x, split - 0.01, -z], [x, split + 0.01, z - 0.035], DARK),
        bx([-x, split + 0.01, -z], [x, d.h, z - 0.03], P),
        bx(
            [x - 0.08, split + 0.1, z - 0.03],
            [x - 0.05, split + 0.5, z],
            METAL,
        ),
        bx(
            [x - 0.08, split - 0.4, z - 0.03],
            [x - 0.05, split - 0.1, z],
            METAL,
        ),
    ]
}

fn build_stove(d: Dims) -> Vec<Part> {
    let (x, z) = (d.w / 2.0, d.d / 2.0);
    let mut v = vec![
        bx([-x, 0.0, -z], [x, d.h - 0.02, z - 0.02], P),
        bx([-x, d.h - 0.02, -z], [x, d.h, z - 0.02], DARK),
        bx([-x + 0.06, 0.15, z - 0.02], [x - 0.06, d.h - 0.25, z], DARK),
    ];
    for (bxz, bzz) in [(-0.5f32, -0.5f32), (0.5, -0.5), (-0.5, 0.5), (0.5, 0.5)] {
        let (cx, cz) = (bxz * x, bzz * (z - 0.02) - 0.01);
        v.push(prism([cx, cz], 0.07, d.h, d.h + 0.01, 6, METAL));
    }
    v
}

fn build_kitchen_counter(d: Dims) -> Vec<Part> {
    let (x, z) = (d.w / 2.0, d.d / 2.0);
    let mut v = vec![
        bx([-x + 0.02, 0.0, -z], [x - 0.02, 0.1, z - 0.08], DARK),
        bx([-x + 0.02, 0.1, -z], [x - 0.02, d.h - 0.04, z - 0.03], P),
        bx([-x, d.h - 0.04, -z], [x, d.h, z], Tint::Fixed("grey")),
    ];
    let doors = ((d.w / 0.6).floor() as u32).clamp(1, 6);
    for i in 0..doors {
        let cx = -x + d.w * (i as f32 + 0.5) / doors as f32;
        v.push(bx(
            [cx - 0.08, d.h - 0.16, z - 0.03],
            [cx + 0.08, d.h - 0.13, z - 0.01],
            METAL,
        ));
    }
    v
}

fn build_sink(d: Dims) -> Vec<Part> {
    let (x, z) = (d.w / 2.0, d.d / 2.0);
    vec![
        bx([-x + 0.02, 0.0, -z], [x - 0.02, d.h - 0.12, z - 0.02], P),
        bx([-x, d.h - 0.12, -z], [x, d.h - 0.02, z], LINEN),
        bx([-0.02, d.h - 0.02, -z], [0.02, d.h, -z + 0.12], METAL),
    ]
}

fn build_toilet(d: Dims) -> Vec<Part> {
    let (x, z) = (d.w / 2.0, d.d / 2.0);
    let r = x.min(0.2);
    vec![
        bx([-x, 0.0, -z], [x, d.h, -z + 0.2], P),
        prism([0.0, z - r], r * 0.8, 0.0, 0.3, 8, P),
        prism([0.0, z - r], r, 0.3, 0.42, 8, P),
        bx([-r * 0.7, 0.0, -z + 0.2], [r * 0.7, 0.3, z - r], P),
    ]
}

fn build_bathtub(d: Dims) -> Vec<Part> {
    let (x, z) = (d.w / 2.0, d.d / 2.0);
    let t = 0.08;
    vec![
        bx([-x + t, 0.0, -z + t], [x - t, 0.12, z - t], P),
        bx([-x, 0.0, -z], [x, d.h, -z + t], P),
        bx([-x, 0.0, z - t], [x, d.h, z], P),
        bx([-x, 0.0, -z + t], [-x + t, d.h, z - t], P),
        bx([x - t, 0.0, -z + t], [x, d.h, z - t], P),
    ]
}

fn build_washing_machine(d: Dims) -> Vec<Part> {
    let (x, z) = (d.w / 2.0, d.d / 2.0);
    vec![
        bx([-x, 0.0, -z], [x, d.h, z - 0.02], P),
        bx(
            [-0.17, d.h * 0.2, z - 0.02],
            [0.17, d.h * 0.2 + 0.34, z],
            DARK,
        ),
        bx(
            [-x + 0.04, d.h - 0.1, z - 0.02],
            [x * 0.2, d.h - 0.04, z],
            METAL,
        ),
    ]
}

fn build_piano(d: Dims) -> Vec<Part> {
    let (x, z) = (d.w / 2.0, d.d / 2.0);
    vec![
        bx([-x, 0.0, -z], [x, d.h, -z + 0.3], P),
        bx([-x, 0.0, -z + 0.3], [-x + 0.06, 0.8, z], P),
        bx([x - 0.06, 0.0, -z + 0.3], [x, 0.8, z], P),
        bx(
            [-x + 0.06, 0.7, -z + 0.3],
            [x - 0.06, 0.74, z - 0.05],
            LINEN,
        ),
    ]
}

/// Every category, in a fixed order.
pub const CATEGORIES: [Category; 25] = [
    Category {
        name: "bed",
        width: (0.95, 1.8),
        depth: (1.95, 2.15),
        height: (0.8, 1.1),
        colors: &["white", "brown", "grey", "blue", "beige", "pink"],
        placement: Placement::AgainstWall,
        small: false,
        build: build_bed,
    },
    Category {
        name: "nightstand",
        width: (0.4, 0.55),
        depth: (0.35, 0.45),
        height: (0.45, 0.6),
        colors: &["white", "brown", "black", "grey"],
        placement: Placement::AgainstWall,
        small: true,
        build: build_nightstand,
    },
    Category {
        name: "wardrobe",
        width: (0.9, 1.8),
        depth: (0.55, 0.62),
        height: (1.9, 2.2),
        colors: &["white", "brown", "grey", "black"],
        placement: Placement::AgainstWall,
        small: false,
        build: build_wardrobe,
    },
    Category {
        name: "dresser",
        width: (0.8, 1.4),
        depth: (0.42, 0.5),
        height: (0.75, 1.0),
        colors: &["white", "brown", "grey", "pink", "yellow"],
        placement: Placement::AgainstWall,
        small: false,
        build: build_dresser,
    },
    Category {
        name: "sofa",
        width: (1.6, 2.4),
        depth: (0.85, 0.95),
        height: (0.8, 0.95),
        colors: &[
            "red", "green", "blue", "grey", "brown", "beige", "black", "purple", "orange",
        ],
        placement: Placement::AgainstWall,
        small: false,
        build: build_sofa,
    },
    Category {
        name: "armchair",
        width: (0.8, 0.95),
        depth: (0.8, 0.9),
        height: (0.8, 0.95),
        colors: &[
            "red", "green", "blue", "grey", "yellow", "purple", "orange", "pink",
        ],
        placement: Placement::AgainstWall,
        small: false,
        build: build_armchair,
    },
    Category {
        name: "coffee table",
        width: (0.8, 1.2),
        depth: (0.5, 0.7),
        height: (0.4, 0.48),
        colors: &["brown", "white", "black", "grey"],
        placement: Placement::Freestanding,
        small: false,
        build: build_coffee_table,
    },
    Category {
        name: "tv stand",
        width: (1.0, 1.6),
        depth: (0.38, 0.45),
        height: (0.45, 0.55),
        colors: &["black", "white", "brown", "grey"],
        placement: Placement::AgainstWall,
        small: false,
        build: build_tv_stand,
    },
    Category {
        name: "television",
        width: (0.9, 1.4),
        depth: (0.25, 0.3),
        height: (1.3, 1.55),
        colors: &["black", "grey"],
        placement: Placement::AgainstWall,
        small: false,
        build: build_television,
    },
    Category {
        name: "bookshelf",
        width: (0.7, 1.2),
        depth: (0.3, 0.38),
        height: (1.5, 2.0),
        colors: &["brown", "white", "black", "grey"],
        placement: Placement::AgainstWall,
        small: true,
        build: build_bookshelf,
    },
    Category {
        name: "dining table",
        width: (1.2, 1.8),
        depth: (0.8, 1.0),
        height: (0.73, 0.77),
        colors: &["brown", "white", "black", "grey"],
        placement: Placement::Freestanding,
        small: false,
        build: build_dining_table,
    },
    Category {
        name: "chair",
        width: (0.42, 0.48),
        depth: (0.45, 0.52),
        height: (0.85, 1.0),
        colors: &["brown", "white", "black", "red", "green", "blue", "yellow"],
        placement: Placement::AgainstWall,
        small: true,
        build: build_chair,
    },
    Category {
        name: "desk",
        width: (1.0, 1.6),
        depth: (0.55, 0.75),
        height: (0.72, 0.76),
        colors: &["brown", "white", "black", "grey"],
        placement: Placement::AgainstWall,
        small: false,
        build: build_desk,
    },
    Category {
        name: "office chair",
        width: (0.55, 0.65),
        depth: (0.55, 0.65),
        height: (0.9, 1.1),
        colors: &["black", "grey", "blue", "red"],
        placement: Placement::AgainstWall,
        small: false,
        build: build_office_chair,
    },
    Category {
        name: "cabinet",
        width: (0.5, 1.0),
        depth: (0.35, 0.45),
        height: (0.8, 1.2),
        colors: &["white", "brown", "grey", "blue", "green", "yellow"],
        placement: Placement::AgainstWall,
        small: true,
        build: build_cabinet,
    },
    Category {
        name: "plant",
        width: (0.35, 0.55),
        depth: (0.35, 0.55),
        height: (0.7, 1.5),
        colors: &["green"],
        placement: Placement::AgainstWall,
        small: true,
        build: build_plant,
    },
    Category {
        name: "floor lamp",
        width: (0.3, 0.45),
        depth: (0.3, 0.45),
        height: (1.5, 1.8),
        colors: &["white", "yellow", "black", "orange", "red"],
        placement: Placement::AgainstWall,
        small: true,
        build: build_floor_lamp,
    },
    Category {
        name: "fridge",
        width: (0.6, 0.8),
        depth: (0.62, 0.72),
        height: (1.7, 2.0),
        colors: &["white", "grey", "black", "red"],
        placement: Placement::AgainstWall,
        small: false,
        build: build_fridge,
    },
    Category {
        name: "stove",
        width: (0.6, 0.75),
        depth: (0.6, 0.65),
        height: (0.88, 0.92),
        colors: &["white", "black", "grey"],
        placement: Placement::AgainstWall,
        small: false,
        build: build_stove,
    },
    Category {
        name: "kitchen counter",
        width: (1.2, 2.6),
        depth: (0.6, 0.65),
        height: (0.88, 0.92),
        colors: &["white", "brown", "grey", "blue", "green", "yellow"],
        placement: Placement::AgainstWall,
        small: false,
        build: build_kitchen_counter,
    },
    Category {
        name: "sink",
        width: (0.5, 0.8),
        depth: (0.42, 0.5),
        height: (0.82, 0.88),
        colors: &["white", "brown", "grey", "blue"],
        placement: Placement::AgainstWall,
        small: false,
        build: build_sink,
    },
    Category {
        name: "toilet",
        width: (0.38, 0.45),
        depth: (0.62, 0.72),
        height: (0.75, 0.82),
        colors: &["white"],
        placement: Placement::AgainstWall,
        small: false,
        build: build_toilet,
    },
    Category {
        name: "bathtub",
        width: (1.5, 1.75),
        depth: (0.7, 0.8),
        height: (0.5, 0.58),
        colors: &["white", "pink", "blue"],
        placement: Placement::AgainstWall,
        small: false,
        build: build_bathtub,
    },
    Category {
        name: "washing machine",
        width: (0.6, 0.62),
        depth: (0.55, 0.62),
        height: (0.84, 0.88),
        colors: &["white", "grey"],
        placement: Placement::AgainstWall,
        small: false,
        build: build_washing_machine,
    },
    Category {
        name: "piano",
        width: (1.4, 1.55),
        depth: (0.55, 0.62),
        height: (1.1, 1.3),
        colors: &["black", "brown", "white"],
        placement: Placement::AgainstWall,
        small: false,
        build: build_piano,
    },
];

/// The category called `name`, if there is one.
pub fn category(name: &str) -> Option<&'static Category> {
    CATEGORIES.iter().find(|c| c.name == name)
}

/// What a room type contains.
#[derive(Clone, Copy, Debug)]
pub struct Furnishing {
    /// Room type ("bedroom", ...).
    pub room_type: &'static str,
    /// Placed first, group by group: the first category of each group that fits is placed, so
    /// every group is represented whenever the room has space for one of its members.
    pub required: &'static [&'static [&'static str]],
    /// Drawn from to fill the room.
    pub optional: &'static [&'static str],
}

/// The room types of the procedural apartments, each with its furniture. Distinct strings, so
/// an apartment never has two rooms with the same type and "the bedroom" is unambiguous.
pub const FURNISHINGS: [Furnishing; 10] = [
    Furnishing {
        room_type: "living room",
        required: &[&["sofa"]],
        optional: &[
            "coffee table",
            "armchair",
            "tv stand",
            "television",
            "bookshelf",
            "plant",
            "floor lamp",
            "piano",
            "cabinet",
            "plant",
        ],
    },
    Furnishing {
        room_type: "kitchen",
        required: &[
            &["kitchen counter", "fridge", "stove"],
            &["fridge", "stove"],
        ],
        optional: &[
            "stove",
            "dining table",
            "chair",
            "cabinet",
            "plant",
            "chair",
        ],
    },
    Furnishing {
        room_type: "bedroom",
        required: &[&["bed"]],
        optional: &[
            "nightstand",
            "wardrobe",
            "dresser",
            "desk",
            "chair",
            "plant",
            "floor lamp",
            "bookshelf",
        ],
    },
    Furnishing {
        room_type: "bathroom",
        required: &[&["toilet"]],
        optional: &["sink", "bathtub", "cabinet", "washing machine", "plant"],
    },
    Furnishing {
        room_type: "hallway",
        required: &[],
        optional: &[
            "plant",
            "cabinet",
            "floor lamp",
            "bookshelf",
            "chair",
            "nightstand",
        ],
    },
    Furnishing {
        room_type: "office",
        required: &[&["desk"]],
        optional: &[
            "office chair",
            "bookshelf",
            "cabinet",
            "plant",
            "floor lamp",
            "armchair",
            "bookshelf",
        ],
    },
    Furnishing {
        room_type: "dining room",
        required: &[&["dining table"]],
        optional: &[
            "chair",
            "chair",
            "cabinet",
            "plant",
            "dresser",
            "floor lamp",
            "piano",
        ],
    },
    Furnishing {
        room_type: "laundry room",
        required: &[&["washing machine"]],
        optional: &["sink", "cabinet", "washing machine", "plant"],
    },
    Furnishing {
        room_type: "storage room",
        required: &[&["cabinet"]],
        optional: &["bookshelf", "wardrobe", "cabinet", "bookshelf"],
    },
    Furnishing {
        room_type: "guest bedroom",
        required: &[&["bed"]],
        optional: &[
            "nightstand",
            "wardrobe",
            "dresser",
            "armchair",
            "plant",
            "floor lamp",
        ],
    },
];

/// The furnishing of `room_type`, if it is one of ours.
pub fn furnishing(room_type: &str) -> Option<&'static Furnishing> {
    FURNISHINGS.iter().find(|f| f.room_type == room_type)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn part_bounds(p: &Part) -> (Vec3, Vec3) {
        match p.shape {
            Shape::Box { min, max, .. } => (min, max),
            Shape::Prism {
                center,
                radius,
                y0,
                y1,
                ..
            } => (
                Vec3::new(center[0] - radius, y0, center[1] - radius),
                Vec3::new(center[0] + radius, y1, center[1] + radius),
            ),
        }
    }

    #[test]
    fn enough_categories_and_colours() {
        assert!(CATEGORIES.len() >= 15);
        assert!(COLORS.len() >= 8);
        for (i, c) in CATEGORIES.iter().enumerate() {
            assert!(
                CATEGORIES[..i].iter().all(|o| o.name != c.name),
                "{}",
                c.name
            );
            assert_eq!(c.name, c.name.to_lowercase());
            for col in c.colors {
                assert!(color(col).is_some(), "{}: {col}", c.name);
            }
        }
    }

    #[test]
    fn parts_stay_inside_the_footprint() {
        for c in &CATEGORIES {
            for (w, d, h) in [
                (c.width.0, c.depth.0, c.height.0),
                (c.width.1, c.depth.1, c.height.1),
            ] {
                let parts = c.build(Dims { w, d, h });
                assert!(!parts.is_empty());
                for p in &parts {
                    let (lo, hi) = part_bounds(p);
                    let eps = 1e-5;
                    assert!(
                        lo.x >= -w / 2.0 - eps && hi.x <= w / 2.0 + eps,
                        "{} x {lo} {hi}",
                        c.name
                    );
                    assert!(
                        lo.z >= -d / 2.0 - eps && hi.z <= d / 2.0 + eps,
                        "{} z {lo} {hi}",
                        c.name
                    );
                    assert!(lo.y >= -eps && hi.y <= h + 0.011, "{} y", c.name);
                    assert!((hi - lo).min_element() > 0.0, "{} degenerate", c.name);
                    if let Tint::Fixed(n) = p.tint {
                        assert!(color(n).is_some(), "{n}");
                    }
                }
            }
        }
    }

    #[test]
    fn walkable_depths() {
        for c in &CATEGORIES {
            if !matches!(c.name, "bed" | "bathtub" | "kitchen counter") {
                assert!(c.depth.1 <= 1.0, "{}", c.name);
            }
            if c.small {
                assert!(c.depth.1 <= 0.55, "{}", c.name);
            }
        }
    }

    #[test]
    fn furnishings_name_known_categories() {
        for f in &FURNISHINGS {
            for c in f.required.iter().flat_map(|g| g.iter()).chain(f.optional) {
                assert!(category(c).is_some(), "{}: {c}", f.room_type);
            }
        }
        for f in ["kitchen", "bedroom", "bathroom"] {
            assert!(!furnishing(f).map_or(&[][..], |f| f.required).is_empty());
        }
        let hall = furnishing("hallway").map(|f| f.optional).unwrap_or(&[]);
        assert!(hall.iter().all(|c| category(c).is_some_and(|c| c.small)));
    }

    #[test]
    fn polygon_tables_are_unit_and_ccw() {
        for poly in [&HEXAGON[..], &OCTAGON[..]] {
            for (i, p) in poly.iter().enumerate() {
                assert!((p[0].hypot(p[1]) - 1.0).abs() < 1e-6);
                let q = poly[(i + 1) % poly.len()];
                // Counter-clockwise seen from above (+Y): the cross product y component of
                // (p, 0, p) x (q, 0, q) is p.z * q.x - p.x * q.z and must be positive.
                assert!(p[1] * q[0] - p[0] * q[1] > 0.0);
            }
        }
    }
}
