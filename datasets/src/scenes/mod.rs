//! The places: eight rooms for the kidnapping set (thesis §3.2) and three settings with a
//! route each for the route set (thesis §4.2), written against [`Builder`].
//!
//! Every room shares the *common elements* of an office building, drawn from one texture
//! description each so they are pixel-identical everywhere: doors with their knobs, light
//! switches, power outlets, skirting, ceiling tiles with lights, office chairs, bins, fire
//! extinguishers and their signs, clocks. What tells places apart is the rest: wall and floor
//! materials, seeded posters, whiteboards, notice boards, paintings, book spines, screens,
//! furniture and its arrangement. Some rooms share more with each other than with the rest
//! (the HP lab has the robot lab's carpet and the north lab's screens), as the thesis found.

pub(crate) mod rooms;
pub(crate) mod settings;

use std::f32::consts::{FRAC_PI_2, PI};

use crate::texgen::Tex;
use crate::world::{Builder, Side, V2, WallId};

pub(crate) const DOOR: Tex = Tex::Door {
    rgb: [150, 108, 66],
};
pub(crate) const CHAIR: Tex = Tex::Fabric {
    rgb: [45, 45, 55],
    seed: 1,
};
pub(crate) const DARK: Tex = Tex::Metal {
    rgb: [32, 32, 36],
    seed: 2,
};
pub(crate) const BIN: Tex = Tex::Metal {
    rgb: [95, 100, 108],
    seed: 3,
};
pub(crate) const RED: Tex = Tex::Paint {
    rgb: [200, 28, 24],
    seed: 4,
};
pub(crate) const DESK_SIDE: Tex = Tex::Metal {
    rgb: [150, 150, 148],
    seed: 5,
};
pub(crate) const SOIL: Tex = Tex::Concrete {
    rgb: [70, 50, 35],
    seed: 6,
};
pub(crate) const POT: Tex = Tex::Concrete {
    rgb: [175, 92, 60],
    seed: 7,
};
pub(crate) const LEAVES: Tex = Tex::Foliage {
    seed: 8,
    holes: true,
};
pub(crate) const HEDGE: Tex = Tex::Foliage {
    seed: 9,
    holes: false,
};
pub(crate) const WOOD_SIDE: Tex = Tex::Wood {
    rgb: [140, 100, 62],
    planks: 4,
    seed: 10,
};

/// Unit vector at an angle.
pub(crate) fn dir(a: f32) -> V2 {
    let (s, c) = a.sin_cos();
    [c, s]
}

fn add(p: V2, q: V2, k: f32) -> V2 {
    [p[0] + q[0] * k, p[1] + q[1] * k]
}

/// A door (0.9 m × 2.05 m) with its knob and the light switch beside it.
pub(crate) fn door(b: &mut Builder, w: WallId, side: Side, u0: f32) {
    b.decal(w, side, u0, 0.0, 0.9, 2.05, DOOR);
    let knob_u = if side == Side::Left {
        u0 + 0.08
    } else {
        u0 + 0.74
    };
    b.decal(w, side, knob_u, 0.93, 0.08, 0.08, Tex::Knob);
    let switch_u = if side == Side::Left {
        u0 - 0.25
    } else {
        u0 + 1.1
    };
    if switch_u > 0.05 && switch_u + 0.1 < b.wall_len(w) {
        b.decal(w, side, switch_u, 1.15, 0.08, 0.12, Tex::Switch);
    }
}

pub(crate) fn outlet(b: &mut Builder, w: WallId, side: Side, u: f32) {
    b.decal(w, side, u, 0.3, 0.08, 0.08, Tex::Outlet);
}

/// A window (1.4 m × 1.2 m, sill at 0.9 m) with a radiator under it.
pub(crate) fn window(b: &mut Builder, w: WallId, side: Side, u0: f32, seed: u32) {
    b.decal(w, side, u0, 0.9, 1.4, 1.2, Tex::Window { seed });
    b.decal(w, side, u0 + 0.1, 0.15, 1.2, 0.5, Tex::Radiator);
}

/// A poster `h` metres high (0.7 h wide) with its bottom at `z0`.
pub(crate) fn poster(b: &mut Builder, w: WallId, side: Side, u0: f32, z0: f32, h: f32, seed: u32) {
    b.decal(w, side, u0, z0, 0.7 * h, h, Tex::Poster { seed });
}

pub(crate) fn whiteboard(b: &mut Builder, w: WallId, side: Side, u0: f32, seed: u32) {
    b.decal(w, side, u0, 0.9, 1.8, 1.0, Tex::Whiteboard { seed });
}

pub(crate) fn notice(b: &mut Builder, w: WallId, side: Side, u0: f32, seed: u32) {
    b.decal(w, side, u0, 1.0, 1.2, 0.9, Tex::Notice { seed });
}

pub(crate) fn clock(b: &mut Builder, w: WallId, side: Side, u0: f32) {
    b.decal(w, side, u0, 2.0, 0.32, 0.32, Tex::Clock);
}

pub(crate) fn fire_point(b: &mut Builder, w: WallId, side: Side, u0: f32, foot: V2) {
    b.decal(w, side, u0, 1.35, 0.2, 0.2, Tex::FireSign);
    let red = b.tiled(RED);
    let dark = b.tiled(DARK);
    b.cylinder(foot, 0.08, 0.25, 0.8, red, dark, false);
}

/// A box whose front (local +y) faces `facing`; returns its index.
#[allow(clippy::too_many_arguments)]
fn furniture(
    b: &mut Builder,
    c: V2,
    width: f32,
    depth: f32,
    facing: f32,
    z0: f32,
    z1: f32,
    sides: Tex,
    top: Tex,
) -> usize {
    let s = b.tiled(sides);
    let t = b.tiled(top);
    b.block(c, width, depth, facing - FRAC_PI_2, z0, z1, s, t)
}

/// A desk (1.4 × 0.7 m) whose user side faces `facing`, optionally with a monitor on it.
pub(crate) fn desk(b: &mut Builder, c: V2, facing: f32, top_seed: u32, screen: Option<u32>) {
    let id = furniture(b, c, 1.4, 0.7, facing, 0.0, 0.74, DESK_SIDE, DESK_SIDE);
    b.block_top_fitted(
        id,
        Tex::DeskTop {
            rgb: [170, 140, 100],
            seed: top_seed,
        },
    );
    if let Some(seed) = screen {
        let back = add(c, dir(facing), -0.2);
        furniture(b, back, 0.08, 0.08, facing, 0.74, 0.86, DARK, DARK);
        let m = furniture(
            b,
            add(back, dir(facing), 0.03),
            0.56,
            0.05,
            facing,
            0.86,
            1.21,
            DARK,
            DARK,
        );
        b.block_face(m, 1, Tex::Screen { seed });
    }
}

/// An office chair; movable.
pub(crate) fn chair(b: &mut Builder, c: V2, facing: f32) {
    b.begin_movable("chair");
    furniture(b, c, 0.48, 0.48, facing, 0.0, 0.47, CHAIR, CHAIR);
    furniture(
        b,
        add(c, dir(facing), -0.21),
        0.46,
        0.07,
        facing,
        0.47,
        0.95,
        CHAIR,
        CHAIR,
    );
    b.end_movable();
}

/// A desk against a wall with its chair in front.
pub(crate) fn workstation(b: &mut Builder, c: V2, facing: f32, top_seed: u32, screen: Option<u32>) {
    desk(b, c, facing, top_seed, screen);
    chair(b, add(c, dir(facing), 0.55), facing + PI);
}

pub(crate) fn bookshelf(b: &mut Builder, c: V2, facing: f32, seed: u32, width: f32) {
    let id = furniture(b, c, width, 0.35, facing, 0.0, 2.0, WOOD_SIDE, WOOD_SIDE);
    b.block_face(id, 1, Tex::Books { seed });
}

pub(crate) fn cabinet(b: &mut Builder, c: V2, facing: f32, rgb: [u8; 3]) {
    let id = furniture(
        b,
        c,
        0.5,
        0.6,
        facing,
        0.0,
        1.3,
        Tex::Metal { rgb, seed: 20 },
        Tex::Metal { rgb, seed: 20 },
    );
    b.block_face(id, 1, Tex::Drawers { rgb });
}

pub(crate) fn sticker_cabinet(b: &mut Builder, c: V2, facing: f32, seed: u32) {
    let m = Tex::Metal {
        rgb: [184, 184, 176],
        seed: 21,
    };
    let id = furniture(b, c, 0.9, 0.5, facing, 0.0, 1.9, m, m);
    b.block_face(id, 1, Tex::Stickers { seed });
}

pub(crate) fn rack(b: &mut Builder, c: V2, facing: f32, seed: u32) {
    let id = furniture(b, c, 0.6, 1.0, facing, 0.0, 2.0, DARK, DARK);
    b.block_face(id, 1, Tex::Rack { seed });
}

pub(crate) fn air_unit(b: &mut Builder, c: V2, facing: f32) {
    let m = Tex::Metal {
        rgb: [205, 205, 198],
        seed: 22,
    };
    let id = furniture(b, c, 1.2, 0.5, facing, 0.0, 1.8, m, m);
    b.block_face(id, 1, Tex::Radiator);
}

pub(crate) fn sofa(b: &mut Builder, c: V2, facing: f32, rgb: [u8; 3], seed: u32) {
    let f = Tex::Fabric { rgb, seed };
    furniture(b, c, 1.8, 0.85, facing, 0.0, 0.45, f, f);
    furniture(
        b,
        add(c, dir(facing), -0.32),
        1.8,
        0.2,
        facing,
        0.45,
        0.85,
        f,
        f,
    );
}

/// A potted plant of foliage radius `r`; movable.
pub(crate) fn plant(b: &mut Builder, c: V2, r: f32) {
    b.begin_movable("plant");
    let pot = b.tiled(POT);
    let soil = b.tiled(SOIL);
    b.cylinder(c, 0.2, 0.0, 0.4, pot, soil, false);
    let leaves = b.fitted(LEAVES, 0.8, 0.8);
    b.cylinder(c, r, 0.4, 1.35, leaves, leaves, true);
    b.end_movable();
}

/// A waste bin; movable.
pub(crate) fn bin(b: &mut Builder, c: V2) {
    b.begin_movable("bin");
    let s = b.tiled(BIN);
    let d = b.tiled(DARK);
    b.cylinder(c, 0.15, 0.0, 0.45, s, d, false);
    b.end_movable();
}

pub(crate) fn round_table(b: &mut Builder, c: V2, r: f32) {
    let s = b.tiled(WOOD_SIDE);
    let t = b.tiled(Tex::Wood {
        rgb: [160, 115, 70],
        planks: 5,
        seed: 23,
    });
    b.cylinder(c, r, 0.0, 0.72, s, t, false);
}

/// A robot on the lab floor: a hazard-striped base with a sensor head.
pub(crate) fn robot(b: &mut Builder, c: V2) {
    let hz = b.fitted(Tex::Hazard, 0.5, 0.5);
    let d = b.tiled(DARK);
    let m = b.tiled(Tex::Metal {
        rgb: [200, 200, 205],
        seed: 24,
    });
    b.cylinder(c, 0.25, 0.0, 0.45, hz, d, false);
    b.cylinder(c, 0.12, 0.45, 0.78, m, d, false);
}
