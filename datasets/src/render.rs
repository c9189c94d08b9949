//! Perspective rendering of a [`World`] by ray casting, one image column at a time.
//!
//! Each column casts one horizontal ray against every wall, box and cylinder in view, then
//! draws what it hit nearest-first into a per-column depth buffer: the vertical faces at their
//! hit distance, the tops and bottoms of boxes and cylinders per row, and finally the floor,
//! ceiling or sky in the rows nothing covered. The geometry is 2.5D (vertical faces, horizontal
//! caps) so a column needs no per-pixel ray, which is what makes a 640×480 frame take a few
//! milliseconds. Textures are sampled bilinearly at the mip level of the pixel's footprint.

use image::RgbImage;
use serde::{Deserialize, Serialize};

use crate::rng::{Fast, round_i32};
use crate::texture::{Sampler, empty_level};
use crate::world::{Grid, Surf, World};

/// Where the camera is: position in metres and heading in radians, counter-clockwise from +x.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub x: f32,
    pub y: f32,
    pub heading: f32,
}

/// The camera: image size, horizontal field of view and lens height above the floor. The
/// default is the thesis' 640 × 480 robot camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    pub width: u32,
    pub height: u32,
    pub hfov_deg: f32,
    pub height_m: f32,
}

impl Default for Camera {
    fn default() -> Self {
        Camera {
            width: 640,
            height: 480,
            hfov_deg: 60.0,
            height_m: 1.0,
        }
    }
}

impl Camera {
    /// Focal length in pixels.
    pub fn focal_px(&self) -> f32 {
        self.width as f32 * 0.5 / (self.hfov_deg.to_radians() * 0.5).tan()
    }
}

/// Renders the world from `pose` with the default camera and no sensor noise.
pub fn render_view(world: &World, pose: Pose) -> RgbImage {
    render(world, &Camera::default(), pose, None)
}

/// Renders the world; with `noise_seed`, adds a little seeded sensor noise as a real camera
/// would (the same seed gives the same noise).
pub fn render(world: &World, cam: &Camera, pose: Pose, noise_seed: Option<u64>) -> RgbImage {
    let w = cam.width.max(1) as usize;
    let h = cam.height.max(1) as usize;
    let f = cam.focal_px();
    let horizon = h as f32 * 0.5;
    let zc = cam.height_m;
    let (s, c) = pose.heading.sin_cos();
    let fwd = [c, s];
    let right = [s, -c];
    let o = [pose.x, pose.y];
    let xmax = (w as f32 * 0.5) / f;

    let ceiling_h = world.ceiling.as_ref().map(|(hc, _)| *hc);
    let indoor = world.indoor;
    let atten_k = if indoor { 0.025 } else { 0.004 };
    let eye = Eye {
        w,
        h,
        f,
        horizon,
        zc,
        fwd,
        right,
        o,
        atten_k,
        ceiling_h,
    };

    let rows = RowTables::new(&eye);
    let vig_r: Vec<f32> = (0..h)
        .map(|r| 1.0 - 0.18 * ((r as f32 + 0.5 - horizon) / horizon).powi(2))
        .collect();

    let view = Visible::new(world, o, fwd, right, xmax);
    let tint = world.lighting.tint();
    let vig_c: Vec<f32> = (0..w)
        .map(|cx| {
            let xs = (cx as f32 + 0.5 - w as f32 * 0.5) / f;
            1.0 - 0.18 * xs * xs / (xmax * xmax)
        })
        .collect();
    let mut img = RgbImage::new(w as u32, h as u32);
    let out = Output {
        stride: w * 3,
        tint,
        noise_seed,
        vig_r: &vig_r,
        vig_c: &vig_c,
    };
    let buf: &mut [u8] = &mut img;
    let open = draw_objects(world, &eye, &view, &rows, &out, buf);
    draw_planes(world, pose, &eye, &rows, &open, &out, buf);
    img
}

/// The camera at its pose: image size, focal length (px), horizon row, lens height, where it
/// stands and looks in the world, and the scene's light falloff.
struct Eye {
    w: usize,
    h: usize,
    f: f32,
    horizon: f32,
    zc: f32,
    fwd: [f32; 2],
    right: [f32; 2],
    o: [f32; 2],
    atten_k: f32,
    ceiling_h: Option<f32>,
}

/// Per-row tables: height factor, and floor/ceiling distance and footprint.
struct RowTables {
    zk: Vec<f32>,
    plane_t: Vec<f32>,
    plane_log2: Vec<f32>,
}

impl RowTables {
    fn new(eye: &Eye) -> RowTables {
        let (h, f, horizon, zc, ceiling_h) = (eye.h, eye.f, eye.horizon, eye.zc, eye.ceiling_h);
        let mut zk = vec![0.0f32; h];
        let mut plane_t = vec![f32::INFINITY; h];
        let mut plane_log2 = vec![0.0f32; h];
        for r in 0..h {
            let dy = horizon - (r as f32 + 0.5);
            zk[r] = dy / f;
            let rise = if dy < 0.0 {
                zc
            } else {
                ceiling_h.map_or(0.0, |hc| hc - zc)
            };
            if rise > 0.0 && dy.abs() > 1e-6 {
                let t = (f * rise / dy.abs()).min(500.0);
                plane_t[r] = t;
                let fp = (t / f).max(0.5 * t * t / (f * rise));
                plane_log2[r] = fp.log2();
            }
        }
        RowTables {
            zk,
            plane_t,
            plane_log2,
        }
    }
}

/// Pass 1, per column: walls, boxes and cylinders. Returns which pixels nothing covered
/// (row-major).
fn draw_objects(
    world: &World,
    eye: &Eye,
    view: &Visible,
    rows: &RowTables,
    out: &Output<'_>,
    buf: &mut [u8],
) -> Vec<bool> {
    let Eye {
        w,
        h,
        f,
        horizon,
        zc,
        fwd,
        right,
        o,
        atten_k,
        ceiling_h,
    } = *eye;
    let mut open = vec![false; w * h];
    let mut col = vec![[0.0f32; 3]; h];
    let mut depth = vec![f32::INFINITY; h];
    let mut hits: Vec<Hit> = Vec::with_capacity(64);
    for cx in 0..w {
        let xs = (cx as f32 + 0.5 - w as f32 * 0.5) / f;
        let d = [fwd[0] + xs * right[0], fwd[1] + xs * right[1]];
        let ctx = Column {
            world,
            o,
            d,
            dlen: d[0].hyp(d[1]),
            f,
            horizon,
            zc,
            atten_k,
            zk: &rows.zk,
        };
        depth.fill(f32::INFINITY);
        ctx.cast(view, &mut hits);
        ctx.draw_hits(&hits, ceiling_h, &mut col, &mut depth);
        for r in 0..h {
            if depth[r] < f32::INFINITY {
                out.put(buf, r, cx, col[r]);
            } else {
                open[r * w + cx] = true;
            }
        }
    }
    open
}

/// Pass 2, per row: floor, ceiling or sky wherever nothing stood. Along a row the plane's
/// distance is constant and its points step linearly, so this runs row-major.
fn draw_planes(
    world: &World,
    pose: Pose,
    eye: &Eye,
    rows: &RowTables,
    open: &[bool],
    out: &Output<'_>,
    buf: &mut [u8],
) {
    let (w, h, f) = (eye.w, eye.h, eye.f);
    let sky = world.sky.map(|s| (&world.textures[s.tex as usize], s));
    let inv_dlen: Vec<f32> = (0..w)
        .map(|cx| {
            let xs = (cx as f32 + 0.5 - w as f32 * 0.5) / f;
            1.0 / (1.0 + xs * xs).sqrt()
        })
        .collect();
    let azimuth: Vec<f32> = (0..w)
        .map(|cx| {
            let xs = (cx as f32 + 0.5 - w as f32 * 0.5) / f;
            (pose.heading + xs.atan()).rem_euclid(std::f32::consts::TAU)
        })
        .collect();
    for r in 0..h {
        let row = &open[r * w..(r + 1) * w];
        if !row.iter().any(|&b| b) {
            continue;
        }
        let below = rows.zk[r] < 0.0;
        let t = rows.plane_t[r];
        let grid = if below {
            Some(&world.floor)
        } else {
            world.ceiling.as_ref().map(|(_, g)| g)
        };
        match grid {
            Some(g) if t.is_finite() => {
                let k = if below { 1.0 } else { 0.95 } / (1.0 + eye.atten_k * t);
                draw_plane_row(world, eye, g, r, t, rows.plane_log2[r], k, row, out, buf);
            }
            _ => {
                for (cx, &is_open) in row.iter().enumerate() {
                    if !is_open {
                        continue;
                    }
                    let c = match sky {
                        Some((tex, s)) => {
                            let tan_el = (rows.zk[r] * inv_dlen[cx]).max(0.0);
                            let c = tex
                                .level(0.0)
                                .sample0(azimuth[cx] * s.su, (0.5 - tan_el).max(0.0) * s.sv);
                            [c[0], c[1], c[2]]
                        }
                        None => [128.0, 128.0, 128.0],
                    };
                    out.put(buf, r, cx, c);
                }
            }
        }
    }
}

/// The open pixels of row `r` on the floor or ceiling grid `g`, at distance `t` and footprint
/// `plane_log2`, lit by `k`.
#[allow(clippy::too_many_arguments)]
fn draw_plane_row(
    world: &World,
    eye: &Eye,
    g: &Grid,
    r: usize,
    t: f32,
    plane_log2: f32,
    k: f32,
    row: &[bool],
    out: &Output<'_>,
    buf: &mut [u8],
) {
    let (w, f, o, fwd, right) = (eye.w, eye.f, eye.o, eye.fwd, eye.right);
    // World point of column cx: base + cx · step.
    let x0s = (0.5 - w as f32 * 0.5) / f;
    let base = [
        o[0] + t * (fwd[0] + x0s * right[0]),
        o[1] + t * (fwd[1] + x0s * right[1]),
    ];
    let step = [t / f * right[0], t / f * right[1]];
    let mut cache: Option<(u16, Sampler<'_>)> = None;
    for (cx, &is_open) in row.iter().enumerate() {
        if !is_open {
            continue;
        }
        let p = [base[0] + cx as f32 * step[0], base[1] + cx as f32 * step[1]];
        let surf = g.at(p[0], p[1]);
        let lvl = match cache {
            Some((id, l)) if id == surf.tex => l,
            _ => {
                let l = world.textures[surf.tex as usize].pick(plane_log2 + surf.log2s);
                cache = Some((surf.tex, l));
                l
            }
        };
        let c = lvl.at(p[0] * surf.su, -p[1] * surf.sv);
        out.put(buf, r, cx, [c[0] * k, c[1] * k, c[2] * k]);
    }
}

/// Writes final pixels: light tint, vignetting, sensor noise, 8-bit rounding.
struct Output<'a> {
    stride: usize,
    tint: [f32; 3],
    noise_seed: Option<u64>,
    vig_r: &'a [f32],
    vig_c: &'a [f32],
}

impl Output<'_> {
    #[inline(always)]
    fn put(&self, buf: &mut [u8], r: usize, cx: usize, p: [f32; 3]) {
        let k = self.vig_c[cx] * self.vig_r[r];
        let n = match self.noise_seed {
            Some(seed) => pixel_noise(seed, r, cx),
            None => 0.0,
        };
        let i = r * self.stride + cx * 3;
        if let Some(px) = buf.get_mut(i..i + 3) {
            for ch in 0..3 {
                // max/min, not clamp: clamp's NaN and ordering checks showed in the profile.
                #[allow(clippy::manual_clamp)]
                let v = (p[ch] * self.tint[ch] * k + n).max(0.0).min(255.0);
                px[ch] = round_i32(v) as u8;
            }
        }
    }
}

/// Triangular noise of about ±2 grey levels, from a hash of the pixel position.
#[inline]
fn pixel_noise(seed: u64, r: usize, c: usize) -> f32 {
    let mut z = seed ^ ((r as u64) << 32 | c as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 31)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z ^= z >> 29;
    let a = (z & 0xff) as f32;
    let b = ((z >> 8) & 0xff) as f32;
    (a + b - 255.0) / 255.0 * 2.5
}

/// Indices of the objects that can appear in the view.
struct Visible {
    walls: Vec<usize>,
    blocks: Vec<usize>,
    cylinders: Vec<usize>,
}

impl Visible {
    fn new(world: &World, o: [f32; 2], fwd: [f32; 2], right: [f32; 2], xmax: f32) -> Visible {
        // Side planes of the view frustum, outward normals.
        let norm = |v: [f32; 2]| {
            let l = v[0].hyp(v[1]);
            [v[0] / l, v[1] / l]
        };
        let nr = norm([right[0] - xmax * fwd[0], right[1] - xmax * fwd[1]]);
        let nl = norm([-right[0] - xmax * fwd[0], -right[1] - xmax * fwd[1]]);
        let visible = |c: [f32; 2], radius: f32| {
            let p = [c[0] - o[0], c[1] - o[1]];
            let dot = |n: [f32; 2]| p[0] * n[0] + p[1] * n[1];
            dot(fwd) > -radius && dot(nr) < radius && dot(nl) < radius
        };
        Visible {
            walls: (0..world.walls.len())
                .filter(|&i| {
                    let w = &world.walls[i];
                    visible(
                        [w.a[0] + w.e[0] * 0.5, w.a[1] + w.e[1] * 0.5],
                        w.len * 0.5 + 0.01,
                    )
                })
                .collect(),
            blocks: (0..world.blocks.len())
                .filter(|&i| {
                    let b = &world.blocks[i];
                    visible(b.c, b.hx.hyp(b.hy) + 0.01)
                })
                .collect(),
            cylinders: (0..world.cylinders.len())
                .filter(|&i| {
                    let c = &world.cylinders[i];
                    visible(c.c, c.r + 0.01)
                })
                .collect(),
        }
    }
}

#[derive(Clone, Copy, Debug)]
enum Kind {
    Wall {
        side: u8,
    },
    Block {
        face: u8,
    },
    /// `front`: the near face is drawn (false when the camera stands inside the circle).
    Cylinder {
        front: bool,
    },
    CylinderBack,
}

#[derive(Clone, Copy, Debug)]
struct Hit {
    t: f32,
    t_far: f32,
    idx: usize,
    kind: Kind,
    u: f32,
    cos_inc: f32,
}

/// One column's ray and the tables it needs.
struct Column<'a> {
    world: &'a World,
    o: [f32; 2],
    d: [f32; 2],
    dlen: f32,
    f: f32,
    horizon: f32,
    zc: f32,
    atten_k: f32,
    zk: &'a [f32],
}

const EPS_T: f32 = 1e-3;

impl Column<'_> {
    /// Every hit of the column's ray with a visible wall, box or cylinder, nearest first.
    fn cast(&self, view: &Visible, hits: &mut Vec<Hit>) {
        hits.clear();
        self.cast_walls(view, hits);
        self.cast_blocks(view, hits);
        self.cast_cylinders(view, hits);
        hits.sort_unstable_by(|a, b| a.t.total_cmp(&b.t));
    }

    /// Hits with the visible walls (either side).
    fn cast_walls(&self, view: &Visible, hits: &mut Vec<Hit>) {
        let (o, d) = (self.o, self.d);
        for &i in &view.walls {
            let wl = &self.world.walls[i];
            let denom = d[0] * wl.e[1] - d[1] * wl.e[0];
            if denom.abs() < 1e-9 {
                continue;
            }
            let wx = wl.a[0] - o[0];
            let wy = wl.a[1] - o[1];
            let t = (wx * wl.e[1] - wy * wl.e[0]) / denom;
            let s = (wx * d[1] - wy * d[0]) / denom;
            if t > EPS_T && (0.0..1.0).contains(&s) {
                // The camera is on the left of a→b when a→b × (o − a) > 0.
                let left = wl.e[0] * (-wy) - wl.e[1] * (-wx) > 0.0;
                hits.push(Hit {
                    t,
                    t_far: t,
                    idx: i,
                    kind: Kind::Wall {
                        side: if left { 0 } else { 1 },
                    },
                    u: s * wl.len,
                    cos_inc: denom.abs() / (self.dlen * wl.len),
                });
            }
        }
    }

    /// Hits with the visible boxes: where the ray enters and leaves each.
    fn cast_blocks(&self, view: &Visible, hits: &mut Vec<Hit>) {
        let (o, d) = (self.o, self.d);
        for &i in &view.blocks {
            let b = &self.world.blocks[i];
            let dx = o[0] - b.c[0];
            let dy = o[1] - b.c[1];
            let ox = dx * b.cos + dy * b.sin;
            let oy = -dx * b.sin + dy * b.cos;
            let ddx = d[0] * b.cos + d[1] * b.sin;
            let ddy = -d[0] * b.sin + d[1] * b.cos;
            let Some((tx0, tx1)) = slab(ox, ddx, b.hx) else {
                continue;
            };
            let Some((ty0, ty1)) = slab(oy, ddy, b.hy) else {
                continue;
            };
            let t_in = tx0.max(ty0);
            let t_out = tx1.min(ty1);
            if t_in >= t_out || t_in <= EPS_T {
                continue;
            }
            let face: u8 = if tx0 > ty0 {
                if ddx > 0.0 { 2 } else { 0 }
            } else if ddy > 0.0 {
                3
            } else {
                1
            };
            let px = ox + t_in * ddx;
            let py = oy + t_in * ddy;
            let (u, cos_inc) = match face {
                0 => (py + b.hy, ddx.abs()),
                1 => (b.hx - px, ddy.abs()),
                2 => (b.hy - py, ddx.abs()),
                _ => (px + b.hx, ddy.abs()),
            };
            hits.push(Hit {
                t: t_in,
                t_far: t_out,
                idx: i,
                kind: Kind::Block { face },
                u,
                cos_inc: cos_inc / self.dlen,
            });
        }
    }

    /// Hits with the visible cylinders: the near face (or, from inside, the ray's start) and, for see-through ones, the far face.
    fn cast_cylinders(&self, view: &Visible, hits: &mut Vec<Hit>) {
        let (o, d) = (self.o, self.d);
        for &i in &view.cylinders {
            let cy = &self.world.cylinders[i];
            let ox = o[0] - cy.c[0];
            let oy = o[1] - cy.c[1];
            let a = d[0] * d[0] + d[1] * d[1];
            let bb = 2.0 * (ox * d[0] + oy * d[1]);
            let cc = ox * ox + oy * oy - cy.r * cy.r;
            let disc = bb * bb - 4.0 * a * cc;
            if disc <= 0.0 {
                continue;
            }
            let sq = disc.sqrt();
            let t0 = (-bb - sq) / (2.0 * a);
            let t1 = (-bb + sq) / (2.0 * a);
            if t1 <= EPS_T {
                continue;
            }
            let u_at = |t: f32| {
                let px = ox + t * d[0];
                let py = oy + t * d[1];
                let cos = ((px * d[0] + py * d[1]) / (cy.r * self.dlen)).abs();
                (py.atan2(px) * cy.r, cos)
            };
            if t0 > EPS_T {
                let (u, cos_inc) = u_at(t0);
                hits.push(Hit {
                    t: t0,
                    t_far: t1,
                    idx: i,
                    kind: Kind::Cylinder { front: true },
                    u,
                    cos_inc,
                });
            } else {
                hits.push(Hit {
                    t: EPS_T,
                    t_far: t1,
                    idx: i,
                    kind: Kind::Cylinder { front: false },
                    u: 0.0,
                    cos_inc: 1.0,
                });
            }
            if cy.alpha {
                let (u, cos_inc) = u_at(t1);
                hits.push(Hit {
                    t: t1,
                    t_far: t1,
                    idx: i,
                    kind: Kind::CylinderBack,
                    u,
                    cos_inc,
                });
            }
        }
    }

    /// Rows whose centres lie between heights `z1` (top) and `z0` at distance `t`.
    #[inline]
    fn rows(&self, t: f32, z0: f32, z1: f32, h: usize) -> (usize, usize) {
        let top = self.horizon - self.f * (z1 - self.zc) / t;
        let bot = self.horizon - self.f * (z0 - self.zc) / t;
        let r0 = (top - 0.5).fceil().clamp(0.0, h as f32) as usize;
        let r1 = (bot - 0.5).fceil().clamp(0.0, h as f32) as usize;
        (r0, r1)
    }

    #[inline]
    fn atten(&self, t: f32) -> f32 {
        1.0 / (1.0 + self.atten_k * t)
    }

    fn draw_hits(
        &self,
        hits: &[Hit],
        ceiling_h: Option<f32>,
        col: &mut [[f32; 3]],
        depth: &mut [f32],
    ) {
        let world = self.world;
        for hit in hits {
            let t = hit.t;
            // Footprint of a pixel on the surface in metres, wider at grazing angles.
            let fp_log2 = (t / self.f * self.dlen / hit.cos_inc.max(0.3)).log2();
            let light = self.atten(t);
            match hit.kind {
                Kind::Wall { side } => {
                    let wl = &world.walls[hit.idx];
                    let surf = wl.surf[side as usize];
                    let shade = wl.shade[side as usize] * light;
                    self.draw_wall(hit, side, fp_log2, shade, col, depth);
                    if let Some(hc) = ceiling_h {
                        let solid = wl.z0 <= 0.0
                            && wl.z1 >= hc
                            && world.textures[surf.tex as usize].mean()[3] > 254.0;
                        if solid {
                            // Everything further along this column is behind a floor-to-ceiling wall.
                            break;
                        }
                    }
                }
                Kind::Block { face } => {
                    let b = &world.blocks[hit.idx];
                    let surf = b.faces[face as usize];
                    let shade = b.shade[face as usize] * light;
                    self.draw_face(t, b.z0, b.z1, hit.u, surf, b.z1, fp_log2, shade, col, depth);
                    let to_local = |p: [f32; 2]| {
                        let dx = p[0] - b.c[0];
                        let dy = p[1] - b.c[1];
                        [
                            dx * b.cos + dy * b.sin + b.hx,
                            -dx * b.sin + dy * b.cos + b.hy,
                        ]
                    };
                    self.draw_cap(hit, b.z0, b.z1, b.top, b.bottom, &to_local, col, depth);
                }
                Kind::Cylinder { front } => {
                    let cy = &world.cylinders[hit.idx];
                    if front {
                        let shade = (0.7 + 0.3 * hit.cos_inc) * light;
                        self.draw_face(
                            t, cy.z0, cy.z1, hit.u, cy.side, cy.z1, fp_log2, shade, col, depth,
                        );
                    }
                    self.draw_cap(hit, cy.z0, cy.z1, cy.top, cy.bottom, &|p| p, col, depth);
                }
                Kind::CylinderBack => {
                    let cy = &world.cylinders[hit.idx];
                    let shade = 0.6 * light;
                    self.draw_face(
                        t, cy.z0, cy.z1, hit.u, cy.side, cy.z1, fp_log2, shade, col, depth,
                    );
                }
            }
        }
    }

    fn draw_wall(
        &self,
        hit: &Hit,
        side: u8,
        fp_log2: f32,
        shade: f32,
        col: &mut [[f32; 3]],
        depth: &mut [f32],
    ) {
        let wl = &self.world.walls[hit.idx];
        let h = col.len();
        let t = hit.t;
        let u = hit.u;
        let (r0, r1) = self.rows(t, wl.z0, wl.z1, h);
        if r0 >= r1 {
            return;
        }
        // Decals under this column, with their mip levels and texture x.
        let none = Sampler {
            level: empty_level(),
            bilinear: false,
        };
        let mut decals: [(f32, f32, f32, f32, Sampler<'_>); 8] = [(0.0, 0.0, 0.0, 0.0, none); 8];
        let mut nd = 0;
        for dc in wl.decals.iter() {
            if dc.side == side && u >= dc.u0 && u < dc.u1 && nd < decals.len() {
                let tex = &self.world.textures[dc.surf.tex as usize];
                let smp = tex.pick(fp_log2 + dc.surf.log2s);
                decals[nd] = (dc.z0, dc.z1, (u - dc.x_ref) * dc.surf.su, dc.surf.sv, smp);
                nd += 1;
            }
        }
        let surf = wl.surf[side as usize];
        let tex = &self.world.textures[surf.tex as usize];
        let lvl = tex.pick(fp_log2 + surf.log2s);
        let tx = if side == 0 { -u * surf.su } else { u * surf.su };
        let skirting = if wl.skirting {
            self.world.skirting
        } else {
            None
        };
        let sk = skirting.map(|s| {
            let tex = &self.world.textures[s.tex as usize];
            (tex.pick(fp_log2 + s.log2s), u * s.su, s.sv)
        });
        for r in r0..r1 {
            if t >= depth[r] {
                continue;
            }
            let z = self.zc + self.zk[r] * t;
            let mut c = None;
            for k in (0..nd).rev() {
                let (z0, z1, dx, sv, l) = decals[k];
                if z >= z0 && z < z1 {
                    let s = l.at(dx, (z1 - z) * sv);
                    if s[3] >= 128.0 {
                        c = Some(s);
                        break;
                    }
                }
            }
            let c = match c {
                Some(c) => c,
                None => match sk {
                    Some((l, sx, sv)) if z < 0.1 => l.at(sx, (0.1 - z) * sv),
                    _ => lvl.at(tx, (wl.z1 - z) * surf.sv),
                },
            };
            if c[3] < 128.0 {
                continue;
            }
            col[r] = [c[0] * shade, c[1] * shade, c[2] * shade];
            depth[r] = t;
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn draw_face(
        &self,
        t: f32,
        z0: f32,
        z1: f32,
        u: f32,
        surf: Surf,
        z_ref: f32,
        fp_log2: f32,
        shade: f32,
        col: &mut [[f32; 3]],
        depth: &mut [f32],
    ) {
        let h = col.len();
        let (r0, r1) = self.rows(t, z0, z1, h);
        if r0 >= r1 {
            return;
        }
        let tex = &self.world.textures[surf.tex as usize];
        let lvl = tex.pick(fp_log2 + surf.log2s);
        let tx = u * surf.su;
        for r in r0..r1 {
            if t >= depth[r] {
                continue;
            }
            let z = self.zc + self.zk[r] * t;
            let c = lvl.at(tx, (z_ref - z) * surf.sv);
            if c[3] < 128.0 {
                continue;
            }
            col[r] = [c[0] * shade, c[1] * shade, c[2] * shade];
            depth[r] = t;
        }
    }

    /// The horizontal top (below the eye) or bottom (above it) of a box or cylinder between the
    /// ray's entry and exit distances. `to_uv` maps a world point to surface metres.
    #[allow(clippy::too_many_arguments)]
    fn draw_cap(
        &self,
        hit: &Hit,
        z0: f32,
        z1: f32,
        top: Surf,
        bottom: Surf,
        to_uv: &dyn Fn([f32; 2]) -> [f32; 2],
        col: &mut [[f32; 3]],
        depth: &mut [f32],
    ) {
        let h = col.len();
        let (plane, surf, shade) = if z1 < self.zc {
            (z1, top, 1.05)
        } else if z0 > self.zc {
            (z0, bottom, 0.7)
        } else {
            return;
        };
        let rise = (self.zc - plane).abs();
        let near = self.horizon + (self.zc - plane) * self.f / hit.t;
        let far = self.horizon + (self.zc - plane) * self.f / hit.t_far;
        let (a, b) = if near < far { (near, far) } else { (far, near) };
        let r0 = (a - 0.5).fceil().clamp(0.0, h as f32) as usize;
        let r1 = (b - 0.5).fceil().clamp(0.0, h as f32) as usize;
        if r0 >= r1 {
            return;
        }
        let tex = &self.world.textures[surf.tex as usize];
        for r in r0..r1 {
            let dy = (self.zk[r] * self.f).abs();
            if dy < 1e-6 {
                continue;
            }
            let t = self.f * rise / dy;
            if t >= depth[r] || t < hit.t * 0.999 || t > hit.t_far * 1.001 {
                continue;
            }
            let p = [self.o[0] + t * self.d[0], self.o[1] + t * self.d[1]];
            let uv = to_uv(p);
            let fp = (t / self.f).max(0.5 * t * t / (self.f * rise.max(0.05)));
            let c = tex
                .pick(fp.log2() + surf.log2s)
                .at(uv[0] * surf.su, uv[1] * surf.sv);
            if c[3] < 128.0 {
                continue;
            }
            let k = shade * self.atten(t);
            col[r] = [c[0] * k, c[1] * k, c[2] * k];
            depth[r] = t;
        }
    }
}

/// Entry and exit distances of a ray through the slab |o + t·d| ≤ half.
#[inline]
fn slab(o: f32, d: f32, half: f32) -> Option<(f32, f32)> {
    if d.abs() < 1e-9 {
        if o.abs() > half {
            return None;
        }
        return Some((f32::NEG_INFINITY, f32::INFINITY));
    }
    let a = (-half - o) / d;
    let b = (half - o) / d;
    Some((a.min(b), a.max(b)))
}
