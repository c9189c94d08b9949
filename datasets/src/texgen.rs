//! The procedural texture library: every surface of the synthetic world.
//!
//! A [`Tex`] is a small, comparable description (kind, colours, seed); [`Tex::build`]
//! rasterises it. Identical descriptions give identical bitmaps, which is how the *common
//! elements* of the thesis (§3.1: "if door knobs are the same in every room then finding one in
//! an image provides little information about which particular room the image came from")
//! arise: the knob, switch, outlet, door, skirting and ceiling textures are the same
//! descriptions in every room, while posters, paintings, notice boards, screens and book
//! spines are seeded per place and differ.
//!
//! Coordinates: `(u, v)` over the unit square, `u` to the right, `v` down. Patterns are
//! periodic over the square where they tile (floors, walls).

use crate::rng::{Fast, Rng, fbm, lattice, mix, value_noise, worley};
use crate::texture::Texture;

type C3 = [f32; 3];

/// One surface pattern. The physical size of one copy is [`Tex::size_m`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Tex {
    Paint {
        rgb: [u8; 3],
        seed: u32,
    },
    Brick {
        brick: [u8; 3],
        mortar: [u8; 3],
        seed: u32,
    },
    Wood {
        rgb: [u8; 3],
        planks: u8,
        seed: u32,
    },
    Tiles {
        a: [u8; 3],
        b: [u8; 3],
        grout: [u8; 3],
        n: u8,
        seed: u32,
    },
    Carpet {
        rgb: [u8; 3],
        seed: u32,
    },
    Stripes {
        a: [u8; 3],
        b: [u8; 3],
        n: u8,
        seed: u32,
    },
    Concrete {
        rgb: [u8; 3],
        seed: u32,
    },
    Terrazzo {
        rgb: [u8; 3],
        seed: u32,
    },
    Foliage {
        seed: u32,
        holes: bool,
    },
    Grass {
        seed: u32,
    },
    Gravel {
        seed: u32,
    },
    Bark {
        seed: u32,
    },
    Ceiling,
    Metal {
        rgb: [u8; 3],
        seed: u32,
    },
    Drawers {
        rgb: [u8; 3],
    },
    Fabric {
        rgb: [u8; 3],
        seed: u32,
    },
    Books {
        seed: u32,
    },
    Screen {
        seed: u32,
    },
    Rack {
        seed: u32,
    },
    Whiteboard {
        seed: u32,
    },
    Notice {
        seed: u32,
    },
    Stickers {
        seed: u32,
    },
    Poster {
        seed: u32,
    },
    Painting {
        seed: u32,
    },
    DeskTop {
        rgb: [u8; 3],
        seed: u32,
    },
    Door {
        rgb: [u8; 3],
    },
    Knob,
    Switch,
    Outlet,
    Radiator,
    Clock,
    ExitSign,
    FireSign,
    Skirting,
    Window {
        seed: u32,
    },
    NamePlate {
        seed: u32,
    },
    Sky {
        seed: u32,
    },
    Flowers {
        seed: u32,
    },
    Hazard,
    Facade {
        seed: u32,
    },
    TreeLine {
        seed: u32,
    },
    Water {
        seed: u32,
    },
    Slats {
        rgb: [u8; 3],
    },
}

impl Tex {
    /// Physical size (width, height) in metres of one copy of the pattern.
    pub(crate) fn size_m(&self) -> (f32, f32) {
        match self {
            Tex::Tiles { .. } => (1.2, 1.2),
            Tex::Concrete { .. } => (2.0, 2.0),
            Tex::Ceiling => (2.4, 2.4),
            Tex::Drawers { .. } => (0.5, 1.3),
            Tex::Fabric { .. } | Tex::Slats { .. } => (0.5, 0.5),
            Tex::Books { .. } => (1.0, 2.0),
            Tex::Screen { .. } => (0.56, 0.35),
            Tex::Rack { .. } => (0.6, 2.0),
            Tex::Whiteboard { .. } => (1.8, 1.0),
            Tex::Notice { .. } => (1.2, 0.9),
            Tex::Stickers { .. } => (0.9, 1.9),
            Tex::Poster { .. } => (0.6, 0.85),
            Tex::Painting { .. } => (0.8, 0.6),
            Tex::DeskTop { .. } => (1.4, 0.7),
            Tex::Door { .. } => (0.9, 2.05),
            Tex::Knob | Tex::Outlet => (0.08, 0.08),
            Tex::Switch => (0.08, 0.12),
            Tex::Radiator => (1.2, 0.5),
            Tex::Clock => (0.32, 0.32),
            Tex::ExitSign => (0.36, 0.18),
            Tex::FireSign => (0.2, 0.2),
            Tex::Skirting => (1.0, 0.1),
            Tex::Window { .. } => (1.4, 1.2),
            Tex::NamePlate { .. } => (0.3, 0.12),
            Tex::Sky { .. } => (1.0, 1.0),
            Tex::Facade { .. } => (3.0, 3.5),
            Tex::TreeLine { .. } => (20.0, 8.0),
            _ => (1.0, 1.0),
        }
    }

    /// Texel dimensions (powers of two).
    pub(crate) fn texels(&self) -> (usize, usize) {
        match self {
            Tex::Paint { .. } | Tex::Metal { .. } | Tex::Bark { .. } | Tex::Hazard => (128, 128),
            Tex::Fabric { .. } | Tex::Water { .. } | Tex::Slats { .. } | Tex::Clock => (128, 128),
            Tex::Drawers { .. } | Tex::Door { .. } => (128, 256),
            Tex::Books { .. } | Tex::Stickers { .. } => (256, 512),
            Tex::Screen { .. } | Tex::DeskTop { .. } | Tex::Radiator => (256, 128),
            Tex::Rack { .. } => (128, 512),
            Tex::Whiteboard { .. } | Tex::TreeLine { .. } => (512, 256),
            Tex::Knob | Tex::Outlet => (32, 32),
            Tex::Switch => (32, 64),
            Tex::ExitSign | Tex::NamePlate { .. } => (128, 64),
            Tex::FireSign => (64, 64),
            Tex::Skirting => (128, 16),
            Tex::Sky { .. } => (1024, 128),
            _ => (256, 256),
        }
    }

    /// Supersamples per texel side: shapes with hard edges are antialiased.
    fn supersampling(&self) -> usize {
        // Larger patterns are sampled at about a pixel per texel or coarser, where one sample
        // per texel is as sharp as the camera; the tiny decals are magnified and need smooth
        // edges.
        match self {
            Tex::Knob | Tex::Switch | Tex::Outlet | Tex::Clock | Tex::ExitSign | Tex::FireSign => 3,
            Tex::NamePlate { .. } => 2,
            _ => 1,
        }
    }

    /// Rasterises the pattern.
    pub(crate) fn build(&self) -> Texture {
        let (w, h) = self.texels();
        let ss = self.supersampling();
        let (wm, hm) = self.size_m();
        let aspect = wm / hm;
        let r = Raster { w, h, ss, aspect };
        match *self {
            Tex::Paint { rgb, seed } => r.rgba(move |u, v| paint(c3(rgb), s64(seed), u, v)),
            Tex::Brick {
                brick,
                mortar,
                seed,
            } => r.opaque(move |u, v| bricks(c3(brick), c3(mortar), s64(seed), u, v, 4, 12)),
            Tex::Wood { rgb, planks, seed } => {
                r.opaque(move |u, v| wood(c3(rgb), planks.max(1), s64(seed), u, v))
            }
            Tex::Tiles {
                a,
                b,
                grout,
                n,
                seed,
            } => r.opaque(move |u, v| {
                tiles(
                    c3(a),
                    c3(b),
                    c3(grout),
                    i32::from(n.max(2)),
                    s64(seed),
                    u,
                    v,
                )
            }),
            Tex::Carpet { rgb, seed } => r.opaque(move |u, v| carpet(c3(rgb), s64(seed), u, v)),
            Tex::Stripes { a, b, n, seed } => {
                r.opaque(move |u, v| stripes(c3(a), c3(b), f32::from(n.max(1)), s64(seed), u, v))
            }
            Tex::Concrete { rgb, seed } => r.opaque(move |u, v| concrete(c3(rgb), s64(seed), u, v)),
            Tex::Terrazzo { rgb, seed } => r.opaque(move |u, v| terrazzo(c3(rgb), s64(seed), u, v)),
            Tex::Foliage { seed, holes } => r.rgba(move |u, v| foliage(s64(seed), holes, u, v)),
            Tex::Grass { seed } => r.opaque(move |u, v| grass(s64(seed), u, v)),
            Tex::Gravel { seed } => r.opaque(move |u, v| gravel(s64(seed), u, v)),
            Tex::Bark { seed } => r.opaque(move |u, v| bark(s64(seed), u, v)),
            Tex::Ceiling => r.opaque(ceiling),
            Tex::Metal { rgb, seed } => r.opaque(move |u, v| metal(c3(rgb), s64(seed), u, v)),
            Tex::Drawers { rgb } => r.opaque(move |u, v| drawers(c3(rgb), u, v)),
            Tex::Fabric { rgb, seed } => r.opaque(move |u, v| fabric(c3(rgb), s64(seed), u, v)),
            Tex::Books { seed } => {
                let shelf = Bookshelf::new(s64(seed));
                r.opaque(move |u, v| shelf.eval(u, v))
            }
            Tex::Screen { seed } => r.shapes(Shapes::screen(s64(seed), aspect)),
            Tex::Rack { seed } => r.shapes(Shapes::rack(s64(seed), aspect)),
            Tex::Whiteboard { seed } => r.shapes(Shapes::whiteboard(s64(seed), aspect)),
            Tex::Notice { seed } => {
                let s = Shapes::notice(s64(seed), aspect).indexed();
                let sd = s64(seed);
                r.opaque(move |u, v| {
                    let cork = cork(sd, u, v);
                    s.eval_over(u * aspect, v, cork)
                })
            }
            Tex::Stickers { seed } => r.shapes(Shapes::stickers(s64(seed), aspect)),
            Tex::Poster { seed } => r.shapes(Shapes::poster(s64(seed), aspect)),
            Tex::Painting { seed } => r.opaque(move |u, v| painting(s64(seed), aspect, u, v)),
            Tex::DeskTop { rgb, seed } => {
                let s = Shapes::desk_top(s64(seed), aspect, c3(rgb)).indexed();
                let sd = s64(seed);
                r.opaque(move |u, v| {
                    let base = scale(c3(rgb), 0.95 + 0.08 * fbm(sd, u, v, 8, 4, 4));
                    s.eval_over(u * aspect, v, base)
                })
            }
            Tex::Door { rgb } => r.opaque(move |u, v| door(c3(rgb), u, v)),
            Tex::Knob => r.rgba(knob),
            Tex::Switch => r.rgba(switch),
            Tex::Outlet => r.rgba(outlet),
            Tex::Radiator => r.opaque(radiator),
            Tex::Clock => r.rgba(clock),
            Tex::ExitSign => r.shapes(Shapes::exit_sign(aspect)),
            Tex::FireSign => {
                let s = Shapes::fire_sign().indexed();
                r.opaque(move |u, v| s.eval(u, v))
            }
            Tex::Skirting => r.opaque(skirting),
            Tex::Window { seed } => r.opaque(move |u, v| window(s64(seed), aspect, u, v)),
            Tex::NamePlate { seed } => r.shapes(Shapes::name_plate(s64(seed), aspect)),
            Tex::Sky { seed } => r.opaque(move |u, v| sky(s64(seed), u, v)),
            Tex::Flowers { seed } => r.opaque(move |u, v| flowers(s64(seed), u, v)),
            Tex::Hazard => r.opaque(|u, v| {
                let k = ((u + v) * 5.0).ffract();
                if k < 0.5 {
                    [0.95, 0.78, 0.1]
                } else {
                    [0.1, 0.1, 0.1]
                }
            }),
            Tex::Facade { seed } => r.opaque(move |u, v| facade(s64(seed), u, v)),
            Tex::TreeLine { seed } => r.rgba(move |u, v| tree_line(s64(seed), u, v)),
            Tex::Water { seed } => r.opaque(move |u, v| water(s64(seed), u, v)),
            Tex::Slats { rgb } => r.rgba(move |u, v| slats(c3(rgb), u, v)),
        }
    }
}

/// A texture's raster: texels, supersamples per texel side and the aspect ratio of its
/// physical size, which patterns drawn in metres scale `u` by.
struct Raster {
    w: usize,
    h: usize,
    ss: usize,
    aspect: f32,
}

impl Raster {
    /// A pattern with its own alpha.
    fn rgba<F>(&self, f: F) -> Texture
    where
        F: Fn(f32, f32) -> [f32; 4] + Sync,
    {
        Texture::from_fn(self.w, self.h, self.ss, f)
    }

    /// An opaque pattern.
    fn opaque<F>(&self, f: F) -> Texture
    where
        F: Fn(f32, f32) -> C3 + Sync,
    {
        Texture::from_fn(self.w, self.h, self.ss, move |u, v| opaque(f(u, v)))
    }

    /// Opaque shapes laid out over the texture's width in metres.
    fn shapes(&self, shapes: Shapes) -> Texture {
        let s = shapes.indexed();
        let aspect = self.aspect;
        self.opaque(move |u, v| s.eval(u * aspect, v))
    }
}

// ---- colour helpers -------------------------------------------------------------------------

fn s64(seed: u32) -> u64 {
    mix(u64::from(seed), 0x7465_7867_656e)
}

fn c3(rgb: [u8; 3]) -> C3 {
    [
        f32::from(rgb[0]) / 255.0,
        f32::from(rgb[1]) / 255.0,
        f32::from(rgb[2]) / 255.0,
    ]
}

fn opaque(c: C3) -> [f32; 4] {
    [c[0], c[1], c[2], 1.0]
}

fn scale(c: C3, k: f32) -> C3 {
    [c[0] * k, c[1] * k, c[2] * k]
}

fn lerp3(a: C3, b: C3, t: f32) -> C3 {
    let t = t.clamp(0.0, 1.0);
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

fn smoothstep(e0: f32, e1: f32, x: f32) -> f32 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// HSV (h in turns) to RGB.
pub(crate) fn hsv(h: f32, s: f32, v: f32) -> C3 {
    let h = (h.ffract() + 1.0).ffract() * 6.0;
    let i = h.ffloor();
    let f = h - i;
    let p = v * (1.0 - s);
    let q = v * (1.0 - s * f);
    let t = v * (1.0 - s * (1.0 - f));
    match i as i32 {
        0 => [v, t, p],
        1 => [q, v, p],
        2 => [p, v, t],
        3 => [p, q, v],
        4 => [t, p, v],
        _ => [v, p, q],
    }
}

fn vivid(rng: &mut Rng) -> C3 {
    hsv(rng.f32(), rng.range(0.55, 0.95), rng.range(0.55, 0.95))
}

/// Per-texel grain, the finest detail a real surface has.
fn grain(seed: u64, u: f32, v: f32) -> f32 {
    lattice(seed, (u * 2048.0) as i32, (v * 2048.0) as i32) - 0.5
}

// ---- tiling materials -----------------------------------------------------------------------

fn paint(c: C3, seed: u64, u: f32, v: f32) -> [f32; 4] {
    let k = 0.9 + 0.16 * fbm(seed, u, v, 3, 3, 5) + 0.06 * grain(seed, u, v);
    opaque(scale(c, k))
}

fn bricks(brick: C3, mortar: C3, seed: u64, u: f32, v: f32, cols: i32, rows: i32) -> C3 {
    let y = v * rows as f32;
    let row = y.ffloor() as i32;
    let x = u * cols as f32 + if row.rem_euclid(2) == 1 { 0.5 } else { 0.0 };
    let col = x.ffloor() as i32;
    let fx = x - x.ffloor();
    let fy = y - y.ffloor();
    let mx = 0.05;
    let my = 0.14;
    let dirt = fbm(seed ^ 1, u, v, 6, 6, 4);
    if fx < mx || fy < my {
        return scale(mortar, 0.85 + 0.25 * dirt + 0.1 * grain(seed, u, v));
    }
    let id_x = col.rem_euclid(cols);
    let id_y = row.rem_euclid(rows);
    let k = 0.78 + 0.4 * lattice(seed, id_x, id_y);
    let hue = 0.9 + 0.2 * lattice(seed ^ 9, id_x, id_y);
    let edge = smoothstep(0.0, 0.06, fx - mx).min(smoothstep(0.0, 0.2, fy - my));
    let n = 0.85 + 0.25 * fbm(seed ^ 2, u, v, 16, 16, 4) + 0.12 * grain(seed, u, v);
    let c = [brick[0] * k * hue, brick[1] * k, brick[2] * k / hue];
    scale(c, n * (0.8 + 0.2 * edge))
}

fn wood(c: C3, planks: u8, seed: u64, u: f32, v: f32) -> C3 {
    let n = f32::from(planks);
    let x = u * n;
    let plank = x.ffloor() as i32;
    let fx = x - x.ffloor();
    let ph = lattice(seed, plank, 0);
    let joint = lattice(seed, plank, 1);
    if fx < 0.02 || (v - joint).abs() < 0.004 {
        return scale(c, 0.45);
    }
    let warp = fbm(seed.wrapping_add(plank as u64), u, v, 2, 3, 4);
    let streak = ((fx * 6.0 + warp * 3.0 + ph * 5.0) * std::f32::consts::TAU).sin() * 0.5 + 0.5;
    let fine = fbm(seed ^ 3, u, v, 32, 4, 3);
    let k =
        (0.78 + 0.3 * ph) * (0.8 + 0.2 * streak) * (0.9 + 0.2 * fine) + 0.05 * grain(seed, u, v);
    scale(c, k)
}

fn tiles(a: C3, b: C3, grout: C3, n: i32, seed: u64, u: f32, v: f32) -> C3 {
    let x = u * n as f32;
    let y = v * n as f32;
    let tx = x.ffloor() as i32;
    let ty = y.ffloor() as i32;
    let fx = x - x.ffloor();
    let fy = y - y.ffloor();
    if fx < 0.03 || fy < 0.03 {
        return scale(grout, 0.9 + 0.2 * fbm(seed, u, v, 8, 8, 3));
    }
    let base = if (tx + ty).rem_euclid(2) == 0 { a } else { b };
    let k = 0.93 + 0.12 * lattice(seed, tx.rem_euclid(n), ty.rem_euclid(n));
    let speck = fbm(seed ^ 5, u, v, 24, 24, 3);
    scale(base, k * (0.92 + 0.12 * speck) + 0.05 * grain(seed, u, v))
}

fn carpet(c: C3, seed: u64, u: f32, v: f32) -> C3 {
    let n = fbm(seed, u, v, 12, 12, 5);
    let loops =
        ((u * 96.0 * std::f32::consts::TAU).sin() * (v * 96.0 * std::f32::consts::TAU).sin()) * 0.5;
    let fleck = if lattice(seed ^ 7, (u * 256.0) as i32, (v * 256.0) as i32) > 0.97 {
        0.25
    } else {
        0.0
    };
    scale(
        c,
        0.75 + 0.4 * n + 0.06 * loops + 0.15 * grain(seed, u, v) + fleck,
    )
}

fn stripes(a: C3, b: C3, n: f32, seed: u64, u: f32, v: f32) -> C3 {
    let fx = (u * n).ffract();
    let base = if fx < 0.5 { a } else { b };
    let pin = if (0.5..0.53).contains(&fx) { 0.7 } else { 1.0 };
    scale(
        base,
        pin * (0.93 + 0.1 * fbm(seed, u, v, 4, 4, 4)) + 0.03 * grain(seed, u, v),
    )
}

fn concrete(c: C3, seed: u64, u: f32, v: f32) -> C3 {
    let n = fbm(seed, u, v, 4, 4, 6);
    let (d1, _, id) = worley(seed ^ 11, u, v, 48);
    let pore = if d1 < 0.09 && (id % 3 == 0) { 0.6 } else { 1.0 };
    let seam = if v < 0.004 || u < 0.003 { 0.7 } else { 1.0 };
    scale(
        c,
        (0.78 + 0.38 * n + 0.08 * grain(seed, u, v)) * pore * seam,
    )
}

fn terrazzo(c: C3, seed: u64, u: f32, v: f32) -> C3 {
    let (d1, _, id) = worley(seed, u, v, 40);
    if d1 < 0.32 {
        let palette: [C3; 5] = [
            [0.95, 0.94, 0.9],
            [0.15, 0.15, 0.15],
            [0.6, 0.3, 0.2],
            [0.5, 0.5, 0.52],
            [0.3, 0.45, 0.35],
        ];
        let p = palette[(mix(seed, id) % 5) as usize];
        return scale(p, 0.9 + 0.1 * grain(seed, u, v));
    }
    scale(
        c,
        0.93 + 0.1 * fbm(seed ^ 1, u, v, 8, 8, 4) + 0.05 * grain(seed, u, v),
    )
}

fn foliage(seed: u64, holes: bool, u: f32, v: f32) -> [f32; 4] {
    let cells = 14;
    let x = u * cells as f32;
    let y = v * cells as f32;
    let cx = x.ffloor() as i32;
    let cy = y.ffloor() as i32;
    let mut best: Option<(u64, C3)> = None;
    for dy in -1..=1 {
        for dx in -1..=1 {
            let gx = cx + dx;
            let gy = cy + dy;
            let wx = if (0..cells).contains(&gx) {
                gx
            } else {
                gx.rem_euclid(cells)
            };
            let wy = if (0..cells).contains(&gy) {
                gy
            } else {
                gy.rem_euclid(cells)
            };
            for j in 0..3u64 {
                let h = mix(seed ^ (j * 0x1234_5678), (wx as u64) << 32 | wy as u64);
                let px = gx as f32 + ((h & 0xffff) as f32 / 65536.0);
                let py = gy as f32 + (((h >> 16) & 0xffff) as f32 / 65536.0);
                let ang = ((h >> 32) & 0xffff) as f32 / 65536.0 * std::f32::consts::PI;
                let len = 0.45 + 0.45 * (((h >> 48) & 0xff) as f32 / 256.0);
                let (s, c) = ang.sin_cos();
                let lx = (x - px) * c + (y - py) * s;
                let ly = -(x - px) * s + (y - py) * c;
                let r = (lx / len).powi(2) + (ly / (len * 0.42)).powi(2);
                if r < 1.0 && best.as_ref().is_none_or(|(bh, _)| h > *bh) {
                    let hue = 0.22 + 0.14 * (((h >> 56) & 0xff) as f32 / 256.0);
                    let val = 0.25 + 0.45 * lattice(seed ^ h, 3, 5);
                    let vein = if ly.abs() < 0.03 * len { 1.2 } else { 1.0 };
                    let shade = 1.0 - 0.35 * r;
                    best = Some((h, scale(hsv(hue, 0.65, val), shade * vein)));
                }
            }
        }
    }
    let light = 0.8 + 0.4 * fbm(seed ^ 99, u, v, 3, 3, 3);
    match best {
        Some((_, c)) => opaque(scale(c, light)),
        None if holes => [0.05, 0.12, 0.04, 0.0],
        None => opaque([0.05, 0.12, 0.04]),
    }
}

fn grass(seed: u64, u: f32, v: f32) -> C3 {
    let n = fbm(seed, u, v, 16, 16, 5);
    let patch = smoothstep(0.55, 0.75, fbm(seed ^ 4, u, v, 3, 3, 3));
    let base = lerp3([0.22, 0.42, 0.13], [0.48, 0.5, 0.2], patch);
    let (d1, _, id) = worley(seed ^ 8, u, v, 36);
    if d1 < 0.12 && mix(seed, id).is_multiple_of(9) {
        return if id % 2 == 0 {
            [0.95, 0.95, 0.9]
        } else {
            [0.95, 0.85, 0.2]
        };
    }
    scale(base, 0.7 + 0.55 * n + 0.25 * grain(seed, u, v))
}

fn gravel(seed: u64, u: f32, v: f32) -> C3 {
    let (d1, d2, id) = worley(seed, u, v, 28);
    if d2 - d1 < 0.07 {
        return [0.22, 0.2, 0.18];
    }
    let h = mix(seed, id);
    let light = 0.45 + 0.35 * ((h & 0xff) as f32 / 255.0);
    let warm = ((h >> 8) & 0xff) as f32 / 255.0 * 0.12;
    let dome = 1.05 - 0.45 * d1;
    scale(
        [light + warm, light + warm * 0.6, light],
        dome + 0.08 * grain(seed, u, v),
    )
}

fn bark(seed: u64, u: f32, v: f32) -> C3 {
    let n = fbm(seed, u, v, 10, 2, 5);
    let ridge = ((u * 10.0 + n * 2.0) * std::f32::consts::TAU).sin() * 0.5 + 0.5;
    scale(
        [0.33, 0.25, 0.18],
        0.55 + 0.5 * ridge * n + 0.1 * grain(seed, u, v),
    )
}

fn ceiling(u: f32, v: f32) -> C3 {
    let x = u * 4.0;
    let y = v * 4.0;
    let fx = x.ffract();
    let fy = y.ffract();
    if fx < 0.025 || fy < 0.025 {
        return [0.72, 0.72, 0.7];
    }
    if (0.25..0.75).contains(&u) && (0.375..0.625).contains(&v) {
        let louver = ((u * 48.0).ffract() < 0.12) || ((v * 48.0).ffract() < 0.12);
        return if louver {
            [0.88, 0.88, 0.86]
        } else {
            [1.0, 1.0, 0.98]
        };
    }
    let s = 0x0000_ce11;
    let (d1, _, id) = worley(s, u, v, 96);
    let fissure = if d1 < 0.12 && id % 4 == 0 { 0.82 } else { 1.0 };
    scale(
        [0.86, 0.86, 0.83],
        fissure * (0.96 + 0.06 * fbm(s, u, v, 8, 8, 3)),
    )
}

fn metal(c: C3, seed: u64, u: f32, v: f32) -> C3 {
    let n = fbm(seed, u, v, 2, 64, 3);
    scale(c, 0.88 + 0.18 * n + 0.03 * grain(seed, u, v))
}

fn drawers(c: C3, u: f32, v: f32) -> C3 {
    let d = v * 3.0;
    let fy = d.ffract();
    if fy < 0.02 || !(0.02..0.98).contains(&u) {
        return scale(c, 0.35);
    }
    if (0.35..0.65).contains(&u) && (0.12..0.16).contains(&fy) {
        return [0.25, 0.25, 0.27];
    }
    if (0.42..0.58).contains(&u) && (0.2..0.28).contains(&fy) {
        let text = (0.23..0.25).contains(&fy) && ((u * 40.0).ffract() < 0.6);
        return if text {
            [0.2, 0.2, 0.2]
        } else {
            [0.95, 0.95, 0.92]
        };
    }
    let bevel = if fy < 0.05 {
        1.12
    } else if fy > 0.95 {
        0.8
    } else {
        1.0
    };
    scale(c, bevel * (0.92 + 0.1 * fbm(17, u, v, 2, 32, 3)))
}

fn fabric(c: C3, seed: u64, u: f32, v: f32) -> C3 {
    let weave = (u * 64.0 * std::f32::consts::TAU).sin() * (v * 64.0 * std::f32::consts::TAU).sin();
    scale(c, 0.85 + 0.08 * weave + 0.2 * fbm(seed, u, v, 6, 6, 4))
}

fn cork(seed: u64, u: f32, v: f32) -> C3 {
    if !(0.025..0.975).contains(&u) || !(0.033..0.967).contains(&v) {
        return scale([0.45, 0.32, 0.2], 0.9 + 0.2 * fbm(seed, u, v, 2, 16, 3));
    }
    let speck = if lattice(seed ^ 3, (u * 300.0) as i32, (v * 220.0) as i32) > 0.85 {
        0.7
    } else {
        1.0
    };
    scale(
        [0.66, 0.48, 0.31],
        speck * (0.85 + 0.3 * fbm(seed, u, v, 16, 12, 4)),
    )
}

fn painting(seed: u64, aspect: f32, u: f32, v: f32) -> C3 {
    let mut rng = Rng::new(seed);
    let frame = [
        rng.range(0.3, 0.7),
        rng.range(0.22, 0.5),
        rng.range(0.1, 0.25),
    ];
    let fw = 0.05;
    if u * aspect < fw || (1.0 - u) * aspect < fw || v < fw || v > 1.0 - fw {
        let bevel = 0.8 + 0.3 * fbm(seed, u, v, 24, 24, 2);
        return scale(frame, bevel);
    }
    let sky_top = hsv(
        rng.range(0.5, 0.68),
        rng.range(0.3, 0.7),
        rng.range(0.6, 0.95),
    );
    let sky_low = hsv(
        rng.range(0.0, 0.15),
        rng.range(0.1, 0.5),
        rng.range(0.8, 1.0),
    );
    let sun = (
        rng.range(0.15, 0.85),
        rng.range(0.12, 0.35),
        rng.range(0.04, 0.09),
    );
    let mut c = lerp3(sky_top, sky_low, v * 1.6);
    if ((u - sun.0) * aspect).hyp(v - sun.1) < sun.2 {
        c = [1.0, 0.92, 0.6];
    }
    let layers = 3;
    for k in 0..layers {
        let base = 0.4 + 0.17 * k as f32;
        let hill = base - 0.18 * value_noise(seed ^ k, u * (3.0 + k as f32 * 2.0), 0.5, 64, 64);
        if v > hill {
            let hue = rng.range(0.2, 0.4) - 0.08 * k as f32;
            let val = 0.65 - 0.15 * k as f32;
            c = scale(
                hsv(hue, 0.55, val),
                0.85 + 0.3 * fbm(seed ^ (k + 10), u, v, 16, 16, 3),
            );
        }
        rng.next_u64();
    }
    c
}

fn door(c: C3, u: f32, v: f32) -> C3 {
    let ax = 0.9;
    let ay = 2.05;
    let x = u * ax;
    let y = v * ay;
    let trim = 0.05;
    if x < trim || x > ax - trim || y < trim {
        return scale(c, 0.62);
    }
    if y > ay - 0.2 {
        return scale([0.62, 0.62, 0.6], 0.9 + 0.15 * fbm(5, u, v, 2, 8, 3));
    }
    let grain = 0.92 + 0.12 * fbm(41, u, v, 3, 24, 4);
    for (y0, y1) in [(0.18f32, 0.95f32), (1.1, 1.75)] {
        let (x0, x1) = (0.17, ax - 0.17);
        if x >= x0 && x <= x1 && y >= y0 && y <= y1 {
            let edge = 0.025;
            if x < x0 + edge || y < y0 + edge {
                return scale(c, 0.72 * grain);
            }
            if x > x1 - edge || y > y1 - edge {
                return scale(c, 1.18 * grain);
            }
            return scale(c, 0.97 * grain);
        }
    }
    scale(c, grain)
}

fn knob(u: f32, v: f32) -> [f32; 4] {
    let d = (u - 0.5).hyp(v - 0.5);
    if d > 0.48 {
        return [0.0; 4];
    }
    if d > 0.3 {
        let ring = if d > 0.44 { 0.55 } else { 0.8 };
        return opaque(scale([0.78, 0.62, 0.3], ring));
    }
    let hl = (u - 0.42).hyp(v - 0.4);
    let k = 0.55 + 0.6 * (1.0 - hl / 0.35).max(0.0);
    opaque(scale([0.85, 0.68, 0.32], k))
}

fn plate(u: f32, v: f32, w: f32, h: f32) -> Option<C3> {
    let m = 0.06;
    if u < m || u > 1.0 - m || v < m * w / h || v > 1.0 - m * w / h {
        return None;
    }
    let shadow = u > 0.88 || v > 0.92;
    Some(if shadow {
        [0.7, 0.69, 0.66]
    } else {
        [0.93, 0.92, 0.88]
    })
}

fn switch(u: f32, v: f32) -> [f32; 4] {
    let Some(base) = plate(u, v, 0.08, 0.12) else {
        return [0.0; 4];
    };
    if (0.33..0.67).contains(&u) && (0.3..0.7).contains(&v) {
        let top = v < 0.5;
        return opaque(if top {
            [0.98, 0.98, 0.96]
        } else {
            [0.76, 0.76, 0.73]
        });
    }
    let screw = (u - 0.5).hyp((v - 0.15) * 1.5) < 0.06 || (u - 0.5).hyp((v - 0.85) * 1.5) < 0.06;
    opaque(if screw { [0.4, 0.4, 0.4] } else { base })
}

fn outlet(u: f32, v: f32) -> [f32; 4] {
    let Some(base) = plate(u, v, 0.08, 0.08) else {
        return [0.0; 4];
    };
    for cy in [0.3f32, 0.7] {
        let d = (u - 0.5).hyp(v - cy);
        if d < 0.16 {
            let hole = (u - 0.42).hyp(v - cy) < 0.035 || (u - 0.58).hyp(v - cy) < 0.035;
            return opaque(if hole {
                [0.05, 0.05, 0.05]
            } else {
                [0.8, 0.79, 0.75]
            });
        }
    }
    opaque(base)
}

fn radiator(u: f32, v: f32) -> C3 {
    if !(0.08..=0.92).contains(&v) {
        return [0.82, 0.82, 0.8];
    }
    let fx = (u * 24.0).ffract();
    scale(
        [0.93, 0.93, 0.9],
        0.55 + 0.45 * (fx * std::f32::consts::PI).sin(),
    )
}

fn clock(u: f32, v: f32) -> [f32; 4] {
    let dx = u - 0.5;
    let dy = v - 0.5;
    let d = dx.hyp(dy);
    if d > 0.5 {
        return [0.0; 4];
    }
    if d > 0.45 {
        return opaque([0.12, 0.12, 0.14]);
    }
    let ang = dx.atan2(-dy);
    let turn = (ang / std::f32::consts::TAU + 1.0).ffract();
    let tick = (turn * 12.0 + 0.5).ffract() - 0.5;
    let major = ((turn * 4.0 + 0.5).ffract() - 0.5).abs() < 0.02;
    if d > 0.35 && d < 0.42 && (tick.abs() < 0.06 || major) {
        return opaque([0.1, 0.1, 0.1]);
    }
    // Ten past ten, the watchmakers' time, the same in every room.
    for (t, len, wdt) in [
        (10.17f32 / 12.0, 0.24f32, 0.025f32),
        (2.0 / 12.0, 0.36, 0.015),
    ] {
        let a = t * std::f32::consts::TAU;
        let (s, c) = a.sin_cos();
        let along = dx * s - dy * c;
        let across = dx * c + dy * s;
        if (0.0..len).contains(&along) && across.abs() < wdt {
            return opaque([0.1, 0.1, 0.1]);
        }
    }
    if d < 0.03 {
        return opaque([0.7, 0.1, 0.1]);
    }
    opaque([0.96, 0.96, 0.94])
}

fn skirting(u: f32, v: f32) -> C3 {
    let lip = v < 0.18;
    scale(
        if lip {
            [0.5, 0.46, 0.42]
        } else {
            [0.32, 0.28, 0.25]
        },
        0.92 + 0.12 * fbm(61, u, v, 16, 2, 3),
    )
}

fn window(seed: u64, aspect: f32, u: f32, v: f32) -> C3 {
    let x = u * aspect;
    let fw = 0.05;
    let mull = 0.025;
    let frame = [0.93, 0.93, 0.92];
    if x < fw || x > aspect - fw || v < fw || v > 1.0 - fw * 1.4 {
        return if v > 1.0 - fw * 1.4 {
            [0.8, 0.8, 0.78]
        } else {
            frame
        };
    }
    if (x - aspect / 2.0).abs() < mull || (v - 0.45).abs() < mull {
        return frame;
    }
    let horizon =
        0.55 + 0.18 * fbm(seed, u, 0.0, 6, 1, 4) - 0.1 * value_noise(seed ^ 2, u * 3.0, 0.0, 3, 1);
    let mut c = if v < horizon {
        lerp3([0.5, 0.66, 0.9], [0.82, 0.88, 0.95], v / horizon)
    } else if v < 0.82 {
        scale(
            [0.16, 0.32, 0.12],
            0.6 + 0.7 * fbm(seed ^ 5, u, v, 24, 24, 3),
        )
    } else {
        scale([0.5, 0.5, 0.5], 0.8 + 0.3 * fbm(seed ^ 6, u, v, 8, 8, 3))
    };
    let streak = ((u * aspect + v) * 3.0).ffract();
    if streak < 0.12 {
        c = lerp3(c, [1.0, 1.0, 1.0], 0.25);
    }
    c
}

fn sky(seed: u64, u: f32, v: f32) -> C3 {
    let base = lerp3([0.33, 0.52, 0.82], [0.75, 0.83, 0.92], v.powf(0.7));
    let n = fbm(seed, u, v, 24, 3, 6);
    let cloud = smoothstep(0.5, 0.72, n) * (1.0 - 0.4 * v);
    lerp3(base, scale([0.97, 0.97, 0.98], 0.9 + 0.1 * n), cloud)
}

fn flowers(seed: u64, u: f32, v: f32) -> C3 {
    let (d1, _, id) = worley(seed, u, v, 20);
    let h = mix(seed, id);
    if d1 < 0.28 && !h.is_multiple_of(3) {
        let palette: [C3; 6] = [
            [0.9, 0.1, 0.15],
            [0.98, 0.85, 0.1],
            [0.6, 0.2, 0.75],
            [0.97, 0.97, 0.95],
            [0.98, 0.5, 0.1],
            [0.95, 0.4, 0.6],
        ];
        if d1 < 0.07 {
            return [0.9, 0.75, 0.2];
        }
        return scale(
            palette[((h >> 8) % 6) as usize],
            0.85 + 0.3 * (1.0 - d1 / 0.28),
        );
    }
    let (e1, _, _) = worley(seed ^ 3, u, v, 50);
    if e1 < 0.3 {
        return scale([0.2, 0.45, 0.15], 0.7 + 0.6 * e1);
    }
    scale([0.3, 0.22, 0.15], 0.8 + 0.4 * fbm(seed, u, v, 16, 16, 3))
}

fn facade(seed: u64, u: f32, v: f32) -> C3 {
    let (x, y) = (u * 3.0, v * 3.5);
    if y > 3.3 {
        return scale([0.75, 0.74, 0.7], 0.9 + 0.15 * fbm(seed, u, v, 8, 2, 3));
    }
    let (wx0, wx1, wy0, wy1) = (0.55, 2.45, 0.7, 2.6);
    if x > wx0 && x < wx1 && y > wy0 && y < wy1 + 0.08 {
        if y > wy1 {
            return [0.8, 0.79, 0.75];
        }
        let f = 0.05;
        if x < wx0 + f
            || x > wx1 - f
            || y < wy0 + f
            || (x - 1.5).abs() < 0.03
            || (y - 1.3).abs() < 0.03
        {
            return [0.9, 0.9, 0.88];
        }
        let refl = 0.15 + 0.25 * ((y - wy0) / (wy1 - wy0)) + 0.1 * fbm(seed ^ 7, u, v, 4, 4, 3);
        return [0.12 + refl * 0.5, 0.16 + refl * 0.6, 0.22 + refl * 0.7];
    }
    bricks([0.62, 0.32, 0.24], [0.72, 0.7, 0.65], seed, u, v, 12, 42)
}

fn tree_line(seed: u64, u: f32, v: f32) -> [f32; 4] {
    let top = 0.25
        + 0.35 * fbm(seed, u, 0.0, 12, 1, 5)
        + 0.15 * value_noise(seed ^ 1, u * 5.0, 0.0, 5, 1);
    if v < top {
        return [0.2, 0.3, 0.2, 0.0];
    }
    let n = fbm(seed ^ 2, u, v, 64, 24, 4);
    opaque(scale([0.12, 0.24, 0.1], 0.6 + 0.8 * n))
}

fn water(seed: u64, u: f32, v: f32) -> C3 {
    let n = fbm(seed, u, v, 6, 6, 4);
    let ripple = ((u * 5.0 + n * 3.0) * std::f32::consts::TAU).sin();
    let hl = if ripple > 0.9 { 0.3 } else { 0.0 };
    [0.18 + hl, 0.36 + hl, 0.5 + hl]
}

fn slats(c: C3, u: f32, v: f32) -> [f32; 4] {
    let fy = (v * 5.0).ffract();
    if fy < 0.18 {
        return [0.0, 0.0, 0.0, 0.0];
    }
    let edge = if (0.25..=0.95).contains(&fy) {
        1.0
    } else {
        0.75
    };
    opaque(scale(c, edge * (0.85 + 0.25 * fbm(77, u, v, 4, 20, 3))))
}

// ---- composed decals ------------------------------------------------------------------------

/// A flat 2D primitive in decal coordinates (`x` ∈ [0, aspect], `y` ∈ [0, 1], `y` down).
#[derive(Clone, Debug)]
enum Prim {
    Rect {
        x0: f32,
        y0: f32,
        x1: f32,
        y1: f32,
    },
    Circle {
        cx: f32,
        cy: f32,
        r: f32,
    },
    Ring {
        cx: f32,
        cy: f32,
        r0: f32,
        r1: f32,
    },
    Tri {
        a: (f32, f32),
        b: (f32, f32),
        c: (f32, f32),
    },
    Star {
        cx: f32,
        cy: f32,
        r: f32,
    },
    Stroke {
        a: (f32, f32),
        b: (f32, f32),
        w: f32,
    },
}

impl Prim {
    fn contains(&self, x: f32, y: f32) -> bool {
        match *self {
            Prim::Rect { x0, y0, x1, y1 } => x >= x0 && x < x1 && y >= y0 && y < y1,
            Prim::Circle { cx, cy, r } => (x - cx).hyp(y - cy) < r,
            Prim::Ring { cx, cy, r0, r1 } => {
                let d = (x - cx).hyp(y - cy);
                d >= r0 && d < r1
            }
            Prim::Tri { a, b, c } => {
                let s = |p: (f32, f32), q: (f32, f32)| {
                    (q.0 - p.0) * (y - p.1) - (q.1 - p.1) * (x - p.0)
                };
                let (d1, d2, d3) = (s(a, b), s(b, c), s(c, a));
                (d1 >= 0.0 && d2 >= 0.0 && d3 >= 0.0) || (d1 <= 0.0 && d2 <= 0.0 && d3 <= 0.0)
            }
            Prim::Star { cx, cy, r } => {
                let dx = x - cx;
                let dy = y - cy;
                let d = dx.hyp(dy);
                if d >= r {
                    return false;
                }
                let a = dy.atan2(dx) / std::f32::consts::TAU * 5.0;
                let t = (a.ffract() + 1.0).ffract();
                let tri = (t - 0.5).abs() * 2.0;
                d < r * (0.45 + 0.55 * tri)
            }
            Prim::Stroke { a, b, w } => {
                let (vx, vy) = (b.0 - a.0, b.1 - a.1);
                let len2 = (vx * vx + vy * vy).max(1e-9);
                let t = (((x - a.0) * vx + (y - a.1) * vy) / len2).clamp(0.0, 1.0);
                (x - a.0 - t * vx).hyp(y - a.1 - t * vy) < w
            }
        }
    }

    fn bbox(&self) -> (f32, f32, f32, f32) {
        match *self {
            Prim::Rect { x0, y0, x1, y1 } => (x0, y0, x1, y1),
            Prim::Circle { cx, cy, r } | Prim::Star { cx, cy, r } => {
                (cx - r, cy - r, cx + r, cy + r)
            }
            Prim::Ring { cx, cy, r1, .. } => (cx - r1, cy - r1, cx + r1, cy + r1),
            Prim::Tri { a, b, c } => (
                a.0.min(b.0).min(c.0),
                a.1.min(b.1).min(c.1),
                a.0.max(b.0).max(c.0),
                a.1.max(b.1).max(c.1),
            ),
            Prim::Stroke { a, b, w } => (
                a.0.min(b.0) - w,
                a.1.min(b.1) - w,
                a.0.max(b.0) + w,
                a.1.max(b.1) + w,
            ),
        }
    }
}

/// A painter's-order list of coloured primitives over a background.
struct Shapes {
    background: C3,
    /// Primitive, colour, bounding box (x0, y0, x1, y1).
    items: Vec<(Prim, C3, BBox)>,
    /// For each cell of a `GRID` × `GRID` grid over the items' extent, the items overlapping
    /// it in painting order, so a texel looks at a few items instead of all of them.
    cells: Vec<Vec<u32>>,
    extent: (f32, f32),
}

const GRID: usize = 16;

type BBox = (f32, f32, f32, f32);

impl Shapes {
    fn new(background: C3) -> Shapes {
        Shapes {
            background,
            items: Vec::new(),
            cells: Vec::new(),
            extent: (1.0, 1.0),
        }
    }

    /// Builds the cell index; call once all items are added.
    fn indexed(mut self) -> Shapes {
        let w = self.items.iter().map(|i| i.2.2).fold(1.0f32, f32::max);
        let h = self.items.iter().map(|i| i.2.3).fold(1.0f32, f32::max);
        self.extent = (w, h);
        let cell =
            |v: f32, ext: f32| ((v / ext * GRID as f32).ffloor().max(0.0) as usize).min(GRID - 1);
        let mut cells = vec![Vec::new(); GRID * GRID];
        for (k, (_, _, b)) in self.items.iter().enumerate() {
            for cy in cell(b.1, h)..=cell(b.3, h) {
                for cx in cell(b.0, w)..=cell(b.2, w) {
                    cells[cy * GRID + cx].push(k as u32);
                }
            }
        }
        self.cells = cells;
        self
    }

    fn add(&mut self, p: Prim, c: C3) {
        let b = p.bbox();
        self.items.push((p, c, b));
    }

    fn eval(&self, x: f32, y: f32) -> C3 {
        self.eval_over(x, y, self.background)
    }

    fn eval_over(&self, x: f32, y: f32, under: C3) -> C3 {
        let hit = |item: &(Prim, C3, BBox)| {
            let (p, c, b) = item;
            (x >= b.0 && x < b.2 && y >= b.1 && y < b.3 && p.contains(x, y)).then_some(*c)
        };
        if self.cells.is_empty() {
            return self.items.iter().rev().find_map(hit).unwrap_or(under);
        }
        let cell =
            |v: f32, ext: f32| ((v / ext * GRID as f32).ffloor().max(0.0) as usize).min(GRID - 1);
        let k = cell(y, self.extent.1) * GRID + cell(x, self.extent.0);
        let list = self.cells.get(k).map_or(&[][..], Vec::as_slice);
        list.iter()
            .rev()
            .find_map(|&i| self.items.get(i as usize).and_then(hit))
            .unwrap_or(under)
    }

    /// Rows of "words": short bars, as text looks from a robot's distance.
    #[allow(clippy::too_many_arguments)]
    fn text(&mut self, rng: &mut Rng, x0: f32, x1: f32, y0: f32, rows: usize, line_h: f32, c: C3) {
        for r in 0..rows {
            let y = y0 + r as f32 * line_h * 1.8;
            let mut x = x0;
            let end = if r + 1 == rows {
                x0 + (x1 - x0) * rng.range(0.3, 0.9)
            } else {
                x1
            };
            while x < end {
                let w = rng.range(line_h * 1.2, line_h * 5.0).min(end - x);
                self.add(
                    Prim::Rect {
                        x0: x,
                        y0: y,
                        x1: x + w,
                        y1: y + line_h,
                    },
                    c,
                );
                x += w + line_h * 0.8;
            }
        }
    }

    fn poster(seed: u64, aspect: f32) -> Shapes {
        let mut rng = Rng::new(seed);
        let bg = if rng.chance(0.3) {
            [0.96, 0.95, 0.92]
        } else {
            vivid(&mut rng)
        };
        let mut s = Shapes::new([0.97, 0.97, 0.95]);
        let m = 0.03;
        s.add(
            Prim::Rect {
                x0: m,
                y0: m,
                x1: aspect - m,
                y1: 1.0 - m,
            },
            bg,
        );
        let n = 3 + rng.below(4);
        for _ in 0..n {
            let c = vivid(&mut rng);
            let cx = rng.range(0.1, aspect - 0.1);
            let cy = rng.range(0.2, 0.75);
            let r = rng.range(0.06, 0.22);
            let p = match rng.below(6) {
                0 => Prim::Circle { cx, cy, r },
                1 => Prim::Ring {
                    cx,
                    cy,
                    r0: r * 0.6,
                    r1: r,
                },
                2 => Prim::Rect {
                    x0: cx - r,
                    y0: cy - r * 0.6,
                    x1: cx + r,
                    y1: cy + r * 0.6,
                },
                3 => Prim::Tri {
                    a: (cx, cy - r),
                    b: (cx - r, cy + r),
                    c: (cx + r, cy + r * 0.7),
                },
                4 => Prim::Star { cx, cy, r },
                _ => Prim::Stroke {
                    a: (cx - r * 1.5, cy - r),
                    b: (cx + r * 1.5, cy + r),
                    w: r * 0.25,
                },
            };
            s.add(p, c);
        }
        let ink = if bg[0] + bg[1] + bg[2] > 1.6 {
            [0.1, 0.1, 0.12]
        } else {
            [0.97, 0.97, 0.95]
        };
        let title_h = rng.range(0.035, 0.06);
        let rows = 1 + rng.below(2);
        s.text(&mut rng, 0.07, aspect - 0.07, 0.07, rows, title_h, ink);
        s.text(&mut rng, 0.07, aspect - 0.07, 0.84, 2, 0.014, ink);
        s
    }

    fn screen(seed: u64, aspect: f32) -> Shapes {
        let mut rng = Rng::new(seed);
        let mut s = Shapes::new([0.06, 0.06, 0.07]);
        let b = 0.05;
        let desk = hsv(rng.f32(), rng.range(0.4, 0.8), rng.range(0.35, 0.7));
        s.add(
            Prim::Rect {
                x0: b,
                y0: b,
                x1: aspect - b,
                y1: 1.0 - b,
            },
            desk,
        );
        s.add(
            Prim::Rect {
                x0: b,
                y0: 0.88,
                x1: aspect - b,
                y1: 1.0 - b,
            },
            [0.18, 0.18, 0.2],
        );
        for k in 0..5 {
            let x = b + 0.02 + k as f32 * 0.06;
            s.add(
                Prim::Rect {
                    x0: x,
                    y0: 0.895,
                    x1: x + 0.04,
                    y1: 0.935,
                },
                vivid(&mut rng),
            );
        }
        for _ in 0..2 + rng.below(2) {
            let w = rng.range(0.5, 0.9);
            let h = rng.range(0.35, 0.6);
            let x0 = rng.range(b + 0.02, (aspect - b - w).max(b + 0.03));
            let y0 = rng.range(b + 0.02, (0.86 - h).max(b + 0.03));
            s.add(
                Prim::Rect {
                    x0,
                    y0,
                    x1: x0 + w,
                    y1: y0 + h,
                },
                [0.95, 0.95, 0.95],
            );
            s.add(
                Prim::Rect {
                    x0,
                    y0,
                    x1: x0 + w,
                    y1: y0 + 0.06,
                },
                vivid(&mut rng),
            );
            if rng.chance(0.5) {
                s.add(
                    Prim::Rect {
                        x0: x0 + 0.03,
                        y0: y0 + 0.1,
                        x1: x0 + w * 0.45,
                        y1: y0 + h - 0.04,
                    },
                    vivid(&mut rng),
                );
                s.text(
                    &mut rng,
                    x0 + w * 0.5,
                    x0 + w - 0.03,
                    y0 + 0.1,
                    5,
                    0.022,
                    [0.25, 0.25, 0.3],
                );
            } else {
                s.text(
                    &mut rng,
                    x0 + 0.03,
                    x0 + w - 0.03,
                    y0 + 0.1,
                    6,
                    0.022,
                    [0.25, 0.25, 0.3],
                );
            }
        }
        s
    }

    fn rack(seed: u64, aspect: f32) -> Shapes {
        let mut rng = Rng::new(seed);
        let mut s = Shapes::new([0.05, 0.05, 0.06]);
        let u = 0.045 / 2.0;
        let mut y = 0.97;
        while y > 0.06 {
            let units = 1 + rng.below(4);
            let h = units as f32 * u;
            let y0 = y - h;
            if rng.chance(0.15) {
                y = y0;
                continue;
            }
            let face = rng.range(0.12, 0.42);
            s.add(
                Prim::Rect {
                    x0: 0.03,
                    y0: y0 + 0.002,
                    x1: aspect - 0.03,
                    y1: y - 0.002,
                },
                [face, face, face * 1.05],
            );
            match rng.below(3) {
                0 => {
                    let mut yy = y0 + 0.006;
                    while yy < y - 0.006 {
                        s.add(
                            Prim::Rect {
                                x0: 0.12,
                                y0: yy,
                                x1: aspect - 0.1,
                                y1: yy + 0.002,
                            },
                            [face * 0.4; 3],
                        );
                        yy += 0.006;
                    }
                }
                1 => {
                    let mut x = 0.1;
                    while x < aspect - 0.08 {
                        s.add(
                            Prim::Rect {
                                x0: x,
                                y0: y0 + 0.005,
                                x1: x + 0.035,
                                y1: y - 0.005,
                            },
                            [face * 1.6; 3],
                        );
                        x += 0.042;
                    }
                }
                _ => {}
            }
            for k in 0..units.min(3) {
                let c = if rng.chance(0.7) {
                    [0.2, 0.95, 0.3]
                } else {
                    [1.0, 0.65, 0.1]
                };
                s.add(
                    Prim::Circle {
                        cx: 0.06,
                        cy: y0 + 0.008 + k as f32 * 0.012,
                        r: 0.004,
                    },
                    c,
                );
            }
            y = y0;
        }
        s
    }

    fn whiteboard(seed: u64, aspect: f32) -> Shapes {
        let mut rng = Rng::new(seed);
        let mut s = Shapes::new([0.72, 0.72, 0.74]);
        s.add(
            Prim::Rect {
                x0: 0.02,
                y0: 0.035,
                x1: aspect - 0.02,
                y1: 0.965,
            },
            [0.96, 0.96, 0.95],
        );
        let inks: [C3; 4] = [
            [0.1, 0.2, 0.7],
            [0.75, 0.1, 0.1],
            [0.08, 0.08, 0.08],
            [0.05, 0.5, 0.2],
        ];
        for _ in 0..6 + rng.below(5) {
            let ink = inks[rng.below(4)];
            let mut p = (rng.range(0.1, aspect - 0.1), rng.range(0.1, 0.9));
            for _ in 0..4 + rng.below(6) {
                let q = (
                    (p.0 + rng.range(-0.25, 0.25)).clamp(0.05, aspect - 0.05),
                    (p.1 + rng.range(-0.2, 0.2)).clamp(0.06, 0.94),
                );
                s.add(
                    Prim::Stroke {
                        a: p,
                        b: q,
                        w: 0.006,
                    },
                    ink,
                );
                p = q;
            }
        }
        for _ in 0..2 + rng.below(2) {
            let ink = inks[rng.below(4)];
            let (x0, y0) = (rng.range(0.1, aspect - 0.5), rng.range(0.1, 0.6));
            let (x1, y1) = (x0 + rng.range(0.2, 0.4), y0 + rng.range(0.12, 0.3));
            for (a, b) in [
                ((x0, y0), (x1, y0)),
                ((x1, y0), (x1, y1)),
                ((x1, y1), (x0, y1)),
                ((x0, y1), (x0, y0)),
            ] {
                s.add(Prim::Stroke { a, b, w: 0.006 }, ink);
            }
        }
        for _ in 0..3 {
            let ink = inks[rng.below(4)];
            let (x0, y0) = (rng.range(0.1, aspect - 0.7), rng.range(0.1, 0.85));
            let mut x = x0;
            let mut prev = (x0, y0);
            while x < x0 + 0.6 {
                x += 0.015;
                let q = (x, y0 + 0.012 * (x * 180.0).sin() + rng.range(-0.004, 0.004));
                s.add(
                    Prim::Stroke {
                        a: prev,
                        b: q,
                        w: 0.004,
                    },
                    ink,
                );
                prev = q;
            }
        }
        s
    }

    fn notice(seed: u64, aspect: f32) -> Shapes {
        let mut rng = Rng::new(seed);
        let mut s = Shapes::new([0.66, 0.48, 0.31]);
        for _ in 0..6 + rng.below(5) {
            let w = rng.range(0.14, 0.3);
            let h = rng.range(0.18, 0.36);
            let x0 = rng.range(0.05, aspect - w - 0.05);
            let y0 = rng.range(0.06, 0.94 - h);
            let paper = match rng.below(5) {
                0 => [0.98, 0.95, 0.6],
                1 => [0.95, 0.75, 0.8],
                2 => [0.7, 0.85, 0.95],
                _ => [0.97, 0.97, 0.96],
            };
            s.add(
                Prim::Rect {
                    x0: x0 + 0.006,
                    y0: y0 + 0.008,
                    x1: x0 + w + 0.006,
                    y1: y0 + h + 0.008,
                },
                [0.35, 0.25, 0.17],
            );
            s.add(
                Prim::Rect {
                    x0,
                    y0,
                    x1: x0 + w,
                    y1: y0 + h,
                },
                paper,
            );
            if rng.chance(0.5) {
                s.add(
                    Prim::Rect {
                        x0: x0 + 0.02,
                        y0: y0 + 0.03,
                        x1: x0 + w - 0.02,
                        y1: y0 + 0.06,
                    },
                    vivid(&mut rng),
                );
            }
            let rows = 4 + rng.below(4);
            s.text(
                &mut rng,
                x0 + 0.02,
                x0 + w - 0.02,
                y0 + 0.09,
                rows,
                0.01,
                [0.2, 0.2, 0.25],
            );
            let pin = if rng.chance(0.5) {
                [0.85, 0.1, 0.1]
            } else {
                [0.1, 0.3, 0.85]
            };
            s.add(
                Prim::Circle {
                    cx: x0 + w / 2.0,
                    cy: y0 + 0.012,
                    r: 0.01,
                },
                pin,
            );
        }
        s
    }

    fn stickers(seed: u64, aspect: f32) -> Shapes {
        let mut rng = Rng::new(seed);
        let mut s = Shapes::new([0.72, 0.72, 0.69]);
        s.add(
            Prim::Rect {
                x0: aspect / 2.0 - 0.004,
                y0: 0.0,
                x1: aspect / 2.0 + 0.004,
                y1: 1.0,
            },
            [0.3, 0.3, 0.3],
        );
        s.add(
            Prim::Rect {
                x0: aspect / 2.0 - 0.04,
                y0: 0.48,
                x1: aspect / 2.0 - 0.025,
                y1: 0.56,
            },
            [0.2, 0.2, 0.22],
        );
        s.add(
            Prim::Rect {
                x0: aspect / 2.0 + 0.025,
                y0: 0.48,
                x1: aspect / 2.0 + 0.04,
                y1: 0.56,
            },
            [0.2, 0.2, 0.22],
        );
        for _ in 0..40 {
            let cx = rng.range(0.04, aspect - 0.04);
            let cy = rng.range(0.2, 0.85);
            let r = rng.range(0.012, 0.035);
            let c = vivid(&mut rng);
            match rng.below(5) {
                0 => s.add(Prim::Circle { cx, cy, r }, c),
                1 => s.add(Prim::Star { cx, cy, r: r * 1.3 }, c),
                2 => {
                    s.add(
                        Prim::Rect {
                            x0: cx - r * 1.6,
                            y0: cy - r * 0.7,
                            x1: cx + r * 1.6,
                            y1: cy + r * 0.7,
                        },
                        [0.97, 0.97, 0.95],
                    );
                    s.add(
                        Prim::Rect {
                            x0: cx - r * 1.4,
                            y0: cy - r * 0.15,
                            x1: cx + r * 1.2,
                            y1: cy + r * 0.15,
                        },
                        c,
                    );
                }
                3 => {
                    s.add(Prim::Circle { cx, cy, r }, [0.97, 0.97, 0.95]);
                    s.add(Prim::Circle { cx, cy, r: r * 0.7 }, c);
                    s.add(Prim::Circle { cx, cy, r: r * 0.3 }, vivid(&mut rng));
                }
                _ => s.add(
                    Prim::Tri {
                        a: (cx, cy - r),
                        b: (cx - r, cy + r * 0.8),
                        c: (cx + r, cy + r * 0.8),
                    },
                    c,
                ),
            }
        }
        s
    }

    fn desk_top(seed: u64, aspect: f32, _wood: C3) -> Shapes {
        let mut rng = Rng::new(seed);
        let mut s = Shapes::new([0.0; 3]);
        // Papers first, then the keyboard and mouse on top.
        for _ in 0..1 + rng.below(3) {
            let x0 = rng.range(0.05, aspect - 0.35);
            let y0 = rng.range(0.05, 0.5);
            s.add(
                Prim::Rect {
                    x0,
                    y0,
                    x1: x0 + 0.3,
                    y1: y0 + 0.42,
                },
                [0.96, 0.96, 0.94],
            );
            s.text(
                &mut rng,
                x0 + 0.03,
                x0 + 0.27,
                y0 + 0.05,
                8,
                0.012,
                [0.3, 0.3, 0.35],
            );
        }
        let kx = rng.range(0.35, aspect - 0.95);
        s.add(
            Prim::Rect {
                x0: kx,
                y0: 0.62,
                x1: kx + 0.64,
                y1: 0.84,
            },
            [0.12, 0.12, 0.13],
        );
        for r in 0..5 {
            for c in 0..15 {
                let x = kx + 0.02 + c as f32 * 0.04;
                let y = 0.64 + r as f32 * 0.04;
                s.add(
                    Prim::Rect {
                        x0: x,
                        y0: y,
                        x1: x + 0.032,
                        y1: y + 0.032,
                    },
                    [0.32, 0.32, 0.34],
                );
            }
        }
        let mx = kx + 0.75;
        s.add(
            Prim::Rect {
                x0: mx,
                y0: 0.6,
                x1: mx + 0.3,
                y1: 0.9,
            },
            hsv(rng.f32(), 0.6, 0.5),
        );
        s.add(
            Prim::Circle {
                cx: mx + 0.15,
                cy: 0.75,
                r: 0.05,
            },
            [0.8, 0.8, 0.82],
        );
        if rng.chance(0.6) {
            let (cx, cy) = (rng.range(0.1, aspect - 0.1), rng.range(0.15, 0.45));
            s.add(Prim::Circle { cx, cy, r: 0.06 }, vivid(&mut rng));
            s.add(Prim::Circle { cx, cy, r: 0.045 }, [0.25, 0.15, 0.08]);
        }
        s
    }

    fn exit_sign(aspect: f32) -> Shapes {
        let w = [0.97, 0.97, 0.95];
        let mut s = Shapes::new(w);
        s.add(
            Prim::Rect {
                x0: 0.03,
                y0: 0.06,
                x1: aspect - 0.03,
                y1: 0.94,
            },
            [0.05, 0.55, 0.25],
        );
        s.add(
            Prim::Rect {
                x0: 0.15,
                y0: 0.2,
                x1: 0.45,
                y1: 0.8,
            },
            w,
        );
        s.add(
            Prim::Rect {
                x0: 0.2,
                y0: 0.26,
                x1: 0.4,
                y1: 0.8,
            },
            [0.05, 0.55, 0.25],
        );
        s.add(
            Prim::Circle {
                cx: 0.72,
                cy: 0.25,
                r: 0.08,
            },
            w,
        );
        s.add(
            Prim::Stroke {
                a: (0.7, 0.35),
                b: (0.62, 0.6),
                w: 0.05,
            },
            w,
        );
        s.add(
            Prim::Stroke {
                a: (0.62, 0.6),
                b: (0.5, 0.82),
                w: 0.045,
            },
            w,
        );
        s.add(
            Prim::Stroke {
                a: (0.62, 0.6),
                b: (0.75, 0.82),
                w: 0.045,
            },
            w,
        );
        s.add(
            Prim::Stroke {
                a: (0.68, 0.42),
                b: (0.85, 0.5),
                w: 0.04,
            },
            w,
        );
        s.add(
            Prim::Tri {
                a: (1.45, 0.5),
                b: (1.25, 0.25),
                c: (1.25, 0.75),
            },
            w,
        );
        s.add(
            Prim::Rect {
                x0: 0.95,
                y0: 0.42,
                x1: 1.27,
                y1: 0.58,
            },
            w,
        );
        s
    }

    fn fire_sign() -> Shapes {
        let w = [0.97, 0.97, 0.95];
        let mut s = Shapes::new(w);
        s.add(
            Prim::Rect {
                x0: 0.05,
                y0: 0.05,
                x1: 0.95,
                y1: 0.95,
            },
            [0.8, 0.08, 0.08],
        );
        s.add(
            Prim::Rect {
                x0: 0.38,
                y0: 0.3,
                x1: 0.62,
                y1: 0.85,
            },
            w,
        );
        s.add(
            Prim::Circle {
                cx: 0.5,
                cy: 0.3,
                r: 0.12,
            },
            w,
        );
        s.add(
            Prim::Stroke {
                a: (0.5, 0.18),
                b: (0.78, 0.12),
                w: 0.04,
            },
            w,
        );
        s
    }

    fn name_plate(seed: u64, aspect: f32) -> Shapes {
        let mut rng = Rng::new(seed);
        let bg = hsv(rng.f32(), rng.range(0.3, 0.8), rng.range(0.15, 0.45));
        let mut s = Shapes::new([0.8, 0.8, 0.78]);
        s.add(
            Prim::Rect {
                x0: 0.03,
                y0: 0.06,
                x1: aspect - 0.03,
                y1: 0.94,
            },
            bg,
        );
        let ink = [0.97, 0.97, 0.95];
        // A room number in big blocky digits, then a name line.
        let mut x = 0.1;
        for _ in 0..3 {
            let d = rng.below(10);
            let segs = DIGITS[d];
            for (k, on) in segs.iter().enumerate() {
                if *on {
                    let (x0, y0, x1, y1) = SEGMENTS[k];
                    s.add(
                        Prim::Rect {
                            x0: x + x0 * 0.18,
                            y0: 0.15 + y0 * 0.4,
                            x1: x + x1 * 0.18,
                            y1: 0.15 + y1 * 0.4,
                        },
                        ink,
                    );
                }
            }
            x += 0.24;
        }
        s.text(&mut rng, 0.1, aspect - 0.1, 0.66, 1, 0.09, ink);
        s
    }
}

/// Seven-segment digits for name plates: segments a-g.
const DIGITS: [[bool; 7]; 10] = [
    [true, true, true, true, true, true, false],
    [false, true, true, false, false, false, false],
    [true, true, false, true, true, false, true],
    [true, true, true, true, false, false, true],
    [false, true, true, false, false, true, true],
    [true, false, true, true, false, true, true],
    [true, false, true, true, true, true, true],
    [true, true, true, false, false, false, false],
    [true, true, true, true, true, true, true],
    [true, true, true, true, false, true, true],
];
const SEGMENTS: [(f32, f32, f32, f32); 7] = [
    (0.0, 0.0, 1.0, 0.15),
    (0.8, 0.0, 1.0, 0.55),
    (0.8, 0.45, 1.0, 1.0),
    (0.0, 0.85, 1.0, 1.0),
    (0.0, 0.45, 0.2, 1.0),
    (0.0, 0.0, 0.2, 0.55),
    (0.0, 0.43, 1.0, 0.57),
];

/// A bookcase front: five shelves of book spines.
struct Bookshelf {
    seed: u64,
    rows: Vec<Vec<(f32, f32, C3, bool)>>,
}

impl Bookshelf {
    fn new(seed: u64) -> Bookshelf {
        let mut rng = Rng::new(seed);
        let rows = (0..5)
            .map(|_| {
                let mut books = Vec::new();
                let mut x = 0.03;
                while x < 0.97 {
                    let w = rng.range(0.015, 0.045);
                    let h = rng.range(0.55, 0.92);
                    let c = hsv(rng.f32(), rng.range(0.3, 0.85), rng.range(0.2, 0.8));
                    let band = rng.chance(0.4);
                    if rng.chance(0.08) {
                        x += rng.range(0.03, 0.12);
                    }
                    books.push((x, h, c, band));
                    x += w;
                }
                books
            })
            .collect();
        Bookshelf { seed, rows }
    }

    fn eval(&self, u: f32, v: f32) -> C3 {
        let wood = scale(
            [0.5, 0.36, 0.22],
            0.9 + 0.15 * fbm(self.seed, u, v, 2, 16, 3),
        );
        if !(0.03..0.97).contains(&u) {
            return wood;
        }
        let r = (v * 5.0).ffloor() as usize;
        let fy = (v * 5.0).ffract();
        if fy > 0.94 {
            return wood;
        }
        let Some(row) = self.rows.get(r) else {
            return wood;
        };
        let i = row.partition_point(|b| b.0 <= u);
        if i == 0 {
            return [0.1, 0.08, 0.06];
        }
        let (x0, h, c, band) = row[i - 1];
        let x1 = row.get(i).map_or(0.97, |b| b.0);
        let height_from_bottom = 0.94 - fy;
        if height_from_bottom > h * 0.94 || x1 - x0 > 0.06 && u > x0 + 0.045 {
            return [0.1, 0.08, 0.06];
        }
        let t = height_from_bottom / (h * 0.94);
        if band && (0.75..0.8).contains(&t) {
            return [0.9, 0.8, 0.4];
        }
        let edge = (u - x0) < 0.002 || (x1 - u) < 0.002;
        if edge { scale(c, 0.6) } else { c }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_texture_builds_with_contrast() {
        let specs = [
            Tex::Paint {
                rgb: [200, 190, 150],
                seed: 1,
            },
            Tex::Brick {
                brick: [150, 70, 50],
                mortar: [190, 185, 175],
                seed: 2,
            },
            Tex::Poster { seed: 3 },
            Tex::Books { seed: 4 },
            Tex::Foliage {
                seed: 5,
                holes: true,
            },
            Tex::Stickers { seed: 6 },
            Tex::Knob,
        ];
        for spec in specs {
            let t = spec.build();
            let l = t.level(0.0);
            let mut min = 255.0f32;
            let mut max = 0.0f32;
            for y in 0..t.height() {
                for x in 0..t.width() {
                    let c = l.sample(x as f32 + 0.5, y as f32 + 0.5);
                    min = min.min(c[1]);
                    max = max.max(c[1]);
                }
            }
            assert!(max - min > 10.0, "{spec:?}: flat texture {min}..{max}");
        }
    }

    #[test]
    fn posters_differ_per_seed_and_repeat_per_seed() {
        let a = Tex::Poster { seed: 10 }.build().mean();
        let b = Tex::Poster { seed: 10 }.build().mean();
        let c = Tex::Poster { seed: 11 }.build().mean();
        assert_eq!(a, b);
        assert_ne!(a, c);
    }
}
