//! The 2.5D world the renderer draws: vertical walls with decals, boxes and cylinders standing
//! on a textured floor, under a textured ceiling or the sky.
//!
//! Scenes are written against [`Builder`], which records texture *descriptions*; turning the
//! descriptions into bitmaps ([`realize`]) happens once for all worlds of a data set, in
//! parallel, with identical descriptions shared, so that common elements are the very same
//! bitmap everywhere.

use std::sync::Arc;

use rayon::prelude::*;

use crate::texgen::Tex;
use crate::texture::Texture;

pub(crate) type V2 = [f32; 2];

/// A texture reference with its scale on a surface: level-0 texels per metre along u and v.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Surf {
    pub(crate) tex: u16,
    pub(crate) su: f32,
    pub(crate) sv: f32,
    /// log2 of the larger scale, to pick mip levels from a footprint in metres.
    pub(crate) log2s: f32,
}

impl Surf {
    fn new(tex: u16, su: f32, sv: f32) -> Surf {
        Surf {
            tex,
            su,
            sv,
            log2s: su.max(sv).max(1e-6).log2(),
        }
    }
}

/// A picture on one side of a wall (`side` 0 = left of a→b, 1 = right).
#[derive(Clone, Debug)]
pub(crate) struct Decal {
    pub(crate) u0: f32,
    pub(crate) u1: f32,
    /// Where texture x = 0 is along the wall (the picture's left edge as seen).
    pub(crate) x_ref: f32,
    pub(crate) z0: f32,
    pub(crate) z1: f32,
    pub(crate) surf: Surf,
    pub(crate) side: u8,
}

/// A vertical rectangle from `a` to `a + e`, `z0..z1` high, seen from both sides.
#[derive(Clone, Debug)]
pub(crate) struct Wall {
    pub(crate) a: V2,
    pub(crate) e: V2,
    pub(crate) len: f32,
    pub(crate) z0: f32,
    pub(crate) z1: f32,
    pub(crate) surf: [Surf; 2],
    pub(crate) shade: [f32; 2],
    pub(crate) decals: Vec<Decal>,
    pub(crate) skirting: bool,
}

/// An oriented box: centre, half sizes along its local axes, rotation, height range.
/// Faces are numbered counter-clockwise from +x local: 0 (+x), 1 (+y), 2 (−x), 3 (−y).
#[derive(Clone, Debug)]
pub(crate) struct Block {
    pub(crate) c: V2,
    pub(crate) hx: f32,
    pub(crate) hy: f32,
    pub(crate) angle: f32,
    pub(crate) cos: f32,
    pub(crate) sin: f32,
    pub(crate) z0: f32,
    pub(crate) z1: f32,
    pub(crate) faces: [Surf; 4],
    pub(crate) top: Surf,
    pub(crate) bottom: Surf,
    pub(crate) shade: [f32; 4],
}

/// Objects that move together between traversals (a chair, a plant, a bench).
#[derive(Clone, Debug, Default)]
pub(crate) struct Group {
    pub(crate) label: &'static str,
    pub(crate) blocks: Vec<usize>,
    pub(crate) cylinders: Vec<usize>,
}

/// A vertical cylinder; `alpha` ones (foliage) draw their back half too, through the holes.
#[derive(Clone, Debug)]
pub(crate) struct Cylinder {
    pub(crate) c: V2,
    pub(crate) r: f32,
    pub(crate) z0: f32,
    pub(crate) z1: f32,
    pub(crate) side: Surf,
    pub(crate) top: Surf,
    pub(crate) bottom: Surf,
    pub(crate) alpha: bool,
}

/// Floor or ceiling materials on a regular grid of cells.
#[derive(Clone, Debug)]
pub(crate) struct Grid {
    pub(crate) x0: f32,
    pub(crate) y0: f32,
    pub(crate) inv_cell: f32,
    pub(crate) nx: usize,
    pub(crate) ny: usize,
    pub(crate) cells: Vec<u16>,
    pub(crate) surfs: Vec<Surf>,
}

impl Grid {
    const CELL_M: f32 = 0.1;

    fn new(bounds: [f32; 4], surf: Surf) -> Grid {
        let nx = (((bounds[2] - bounds[0]) / Self::CELL_M).ceil() as usize).max(1);
        let ny = (((bounds[3] - bounds[1]) / Self::CELL_M).ceil() as usize).max(1);
        Grid {
            x0: bounds[0],
            y0: bounds[1],
            inv_cell: 1.0 / Self::CELL_M,
            nx,
            ny,
            cells: vec![0; nx * ny],
            surfs: vec![surf],
        }
    }

    fn paint(&mut self, surf: Surf, inside: impl Fn(f32, f32) -> bool) {
        let id = self.surfs.len() as u16;
        self.surfs.push(surf);
        for j in 0..self.ny {
            for i in 0..self.nx {
                let x = self.x0 + (i as f32 + 0.5) / self.inv_cell;
                let y = self.y0 + (j as f32 + 0.5) / self.inv_cell;
                if inside(x, y) {
                    self.cells[j * self.nx + i] = id;
                }
            }
        }
    }

    /// The surface at a point; outside the grid, the default (first) one.
    #[inline]
    pub(crate) fn at(&self, x: f32, y: f32) -> Surf {
        let i = crate::rng::round_i32((x - self.x0) * self.inv_cell - 0.5);
        let j = crate::rng::round_i32((y - self.y0) * self.inv_cell - 0.5);
        let k = if i >= 0 && j >= 0 && (i as usize) < self.nx && (j as usize) < self.ny {
            self.cells[j as usize * self.nx + i as usize] as usize
        } else {
            0
        };
        self.surfs[k.min(self.surfs.len() - 1)]
    }
}

/// Scene lighting: overall brightness and colour temperature of the light.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lighting {
    /// Multiplies every pixel (1 = nominal exposure).
    pub brightness: f32,
    /// Colour temperature of the light in kelvin; 5500 K is neutral.
    pub colour_temperature_k: f32,
    /// Direction the key light (sun outdoors) comes from, radians from +x.
    pub light_angle: f32,
}

impl Default for Lighting {
    fn default() -> Self {
        Lighting {
            brightness: 1.0,
            colour_temperature_k: 5500.0,
            light_angle: 0.7,
        }
    }
}

impl Lighting {
    /// Per-channel multipliers of the light: warm light is red-heavy, cool light blue-heavy.
    pub(crate) fn tint(&self) -> [f32; 3] {
        let t = ((self.colour_temperature_k - 5500.0) / 3000.0).clamp(-1.0, 1.0);
        let b = self.brightness;
        [
            b * (1.0 - 0.13 * t),
            b * (1.0 - 0.02 * t.abs()),
            b * (1.0 + 0.17 * t),
        ]
    }
}

/// A renderable world. Cheap to clone: textures are shared.
#[derive(Clone)]
pub struct World {
    pub(crate) name: String,
    pub(crate) indoor: bool,
    pub(crate) textures: Vec<Arc<Texture>>,
    pub(crate) walls: Vec<Wall>,
    pub(crate) blocks: Vec<Block>,
    pub(crate) cylinders: Vec<Cylinder>,
    pub(crate) floor: Grid,
    pub(crate) ceiling: Option<(f32, Grid)>,
    pub(crate) sky: Option<Surf>,
    pub(crate) skirting: Option<Surf>,
    pub(crate) lighting: Lighting,
    pub(crate) groups: Vec<Group>,
}

impl std::fmt::Debug for World {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("World")
            .field("name", &self.name)
            .field("walls", &self.walls.len())
            .field("blocks", &self.blocks.len())
            .field("cylinders", &self.cylinders.len())
            .field("textures", &self.textures.len())
            .field("lighting", &self.lighting)
            .finish()
    }
}

impl World {
    /// The world's name (room or setting).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The lighting the world is rendered with.
    pub fn lighting(&self) -> Lighting {
        self.lighting
    }

    /// The same world under other light.
    pub fn with_lighting(&self, lighting: Lighting) -> World {
        let mut w = self.clone();
        w.lighting = lighting;
        w.compute_shading();
        w
    }

    /// Orientation shading of every vertical face from the key light: indoors a gentle
    /// difference between walls, outdoors sunlit and shaded sides.
    pub(crate) fn compute_shading(&mut self) {
        let (ls, lc) = self.lighting.light_angle.sin_cos();
        let indoor = self.indoor;
        let shade = |nx: f32, ny: f32| {
            let d = nx * lc + ny * ls;
            if indoor {
                0.82 + 0.18 * d
            } else {
                0.62 + 0.45 * d.max(0.0)
            }
        };
        for w in &mut self.walls {
            let nx = -w.e[1] / w.len;
            let ny = w.e[0] / w.len;
            w.shade = [shade(nx, ny), shade(-nx, -ny)];
        }
        for b in &mut self.blocks {
            for (k, s) in b.shade.iter_mut().enumerate() {
                let a = b.angle + k as f32 * std::f32::consts::FRAC_PI_2;
                *s = shade(a.cos(), a.sin());
            }
        }
    }

    /// Centre of a movable group (mean of its parts' centres).
    pub(crate) fn group_centre(&self, g: usize) -> Option<V2> {
        let grp = self.groups.get(g)?;
        let pts: Vec<V2> = grp
            .blocks
            .iter()
            .filter_map(|&i| self.blocks.get(i).map(|b| b.c))
            .chain(
                grp.cylinders
                    .iter()
                    .filter_map(|&i| self.cylinders.get(i).map(|c| c.c)),
            )
            .collect();
        if pts.is_empty() {
            return None;
        }
        let n = pts.len() as f32;
        Some([
            pts.iter().map(|p| p[0]).sum::<f32>() / n,
            pts.iter().map(|p| p[1]).sum::<f32>() / n,
        ])
    }

    /// Moves a group by `(dx, dy)` and turns it by `dangle` about its centre.
    pub(crate) fn move_group(&mut self, g: usize, dx: f32, dy: f32, dangle: f32) {
        let Some(centre) = self.group_centre(g) else {
            return;
        };
        let Some(grp) = self.groups.get(g).cloned() else {
            return;
        };
        let (s, c) = dangle.sin_cos();
        let place = |p: V2| {
            let rx = p[0] - centre[0];
            let ry = p[1] - centre[1];
            [
                centre[0] + rx * c - ry * s + dx,
                centre[1] + rx * s + ry * c + dy,
            ]
        };
        for i in grp.blocks {
            if let Some(b) = self.blocks.get_mut(i) {
                b.c = place(b.c);
                b.angle += dangle;
                let (sn, cs) = b.angle.sin_cos();
                b.sin = sn;
                b.cos = cs;
            }
        }
        for i in grp.cylinders {
            if let Some(cy) = self.cylinders.get_mut(i) {
                cy.c = place(cy.c);
            }
        }
        self.compute_shading();
    }

    /// Distance from a point to the nearest obstacle surface (walls, boxes, cylinders), in
    /// metres; negative inside a box or cylinder. For checking camera paths.
    pub fn clearance(&self, x: f32, y: f32) -> f32 {
        let mut best = f32::MAX;
        for w in &self.walls {
            if w.z0 > 1.5 {
                continue;
            }
            let t =
                (((x - w.a[0]) * w.e[0] + (y - w.a[1]) * w.e[1]) / (w.len * w.len)).clamp(0.0, 1.0);
            let d = (x - w.a[0] - t * w.e[0]).hypot(y - w.a[1] - t * w.e[1]);
            best = best.min(d);
        }
        for b in &self.blocks {
            if b.z0 > 1.5 {
                continue;
            }
            let dx = x - b.c[0];
            let dy = y - b.c[1];
            let lx = dx * b.cos + dy * b.sin;
            let ly = -dx * b.sin + dy * b.cos;
            let qx = lx.abs() - b.hx;
            let qy = ly.abs() - b.hy;
            let outside = qx.max(0.0).hypot(qy.max(0.0));
            let inside = qx.max(qy).min(0.0);
            best = best.min(outside + inside);
        }
        for c in &self.cylinders {
            if c.z0 > 1.5 {
                continue;
            }
            best = best.min((x - c.c[0]).hypot(y - c.c[1]) - c.r);
        }
        best
    }
}

/// A world before its textures exist.
pub(crate) struct WorldSpec {
    pub(crate) specs: Vec<Tex>,
    pub(crate) world: World,
}

/// Turns texture descriptions into bitmaps for many worlds at once, building each distinct
/// description once (in parallel) and sharing it.
pub(crate) fn realize(specs: Vec<WorldSpec>) -> Vec<World> {
    let mut unique: Vec<Tex> = Vec::new();
    for s in &specs {
        for t in &s.specs {
            if !unique.contains(t) {
                unique.push(*t);
            }
        }
    }
    let built: Vec<Arc<Texture>> = unique.par_iter().map(|t| Arc::new(t.build())).collect();
    specs
        .into_iter()
        .map(|s| {
            let mut world = s.world;
            world.textures = s
                .specs
                .iter()
                .map(|t| {
                    let i = unique.iter().position(|u| u == t).unwrap_or(0);
                    Arc::clone(&built[i])
                })
                .collect();
            world
        })
        .collect()
}

/// Index of a wall in the builder.
#[derive(Clone, Copy, Debug)]
pub(crate) struct WallId(pub(crate) usize);

/// Records a scene.
pub(crate) struct Builder {
    specs: Vec<Tex>,
    world: World,
    group: Option<usize>,
}

/// Which side of a wall a decal is on, relative to a→b.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Side {
    Left,
    Right,
}

impl Builder {
    /// A world over `bounds` (x0, y0, x1, y1) with a default floor.
    pub(crate) fn new(name: &str, indoor: bool, bounds: [f32; 4], floor: Tex) -> Builder {
        let mut b = Builder {
            specs: Vec::new(),
            world: World {
                name: name.to_owned(),
                indoor,
                textures: Vec::new(),
                walls: Vec::new(),
                blocks: Vec::new(),
                cylinders: Vec::new(),
                floor: Grid::new(bounds, Surf::new(0, 1.0, 1.0)),
                ceiling: None,
                sky: None,
                skirting: None,
                lighting: Lighting::default(),
                groups: Vec::new(),
            },
            group: None,
        };
        let f = b.tiled(floor);
        b.world.floor.surfs[0] = f;
        if indoor {
            b.world.skirting = Some(b.tiled(Tex::Skirting));
        }
        b
    }

    fn tex(&mut self, t: Tex) -> u16 {
        if let Some(i) = self.specs.iter().position(|s| *s == t) {
            return i as u16;
        }
        self.specs.push(t);
        (self.specs.len() - 1) as u16
    }

    /// A surface repeating the pattern at its natural size.
    pub(crate) fn tiled(&mut self, t: Tex) -> Surf {
        let (w, h) = t.size_m();
        self.fitted(t, w, h)
    }

    /// A surface on which one copy of the pattern spans `w_m` × `h_m`.
    pub(crate) fn fitted(&mut self, t: Tex, w_m: f32, h_m: f32) -> Surf {
        let (tw, th) = t.texels();
        let id = self.tex(t);
        Surf::new(id, tw as f32 / w_m.max(1e-3), th as f32 / h_m.max(1e-3))
    }

    pub(crate) fn ceiling(&mut self, height: f32, t: Tex) {
        let s = self.tiled(t);
        let bounds = self.bounds();
        self.world.ceiling = Some((height, Grid::new(bounds, s)));
    }

    pub(crate) fn sky(&mut self, t: Tex) {
        // The sky texture wraps once around the horizon; v spans tan(elevation) 0.5 .. 0.
        let (tw, th) = t.texels();
        let id = self.tex(t);
        self.world.sky = Some(Surf::new(
            id,
            tw as f32 / std::f32::consts::TAU,
            th as f32 / 0.5,
        ));
    }

    fn bounds(&self) -> [f32; 4] {
        let g = &self.world.floor;
        [
            g.x0,
            g.y0,
            g.x0 + g.nx as f32 / g.inv_cell,
            g.y0 + g.ny as f32 / g.inv_cell,
        ]
    }

    pub(crate) fn floor_rect(&mut self, r: [f32; 4], t: Tex) {
        let s = self.tiled(t);
        self.world
            .floor
            .paint(s, |x, y| x >= r[0] && x < r[2] && y >= r[1] && y < r[3]);
    }

    pub(crate) fn floor_where(&mut self, t: Tex, inside: impl Fn(f32, f32) -> bool) {
        let s = self.tiled(t);
        self.world.floor.paint(s, inside);
    }

    pub(crate) fn wall(
        &mut self,
        a: V2,
        b: V2,
        z0: f32,
        z1: f32,
        left: Surf,
        right: Surf,
    ) -> WallId {
        let e = [b[0] - a[0], b[1] - a[1]];
        let len = e[0].hypot(e[1]).max(1e-4);
        self.world.walls.push(Wall {
            a,
            e,
            len,
            z0,
            z1,
            surf: [left, right],
            shade: [1.0, 1.0],
            decals: Vec::new(),
            skirting: self.world.indoor && z0 <= 0.0,
        });
        WallId(self.world.walls.len() - 1)
    }

    /// Four walls of a room, counter-clockwise from the south-west corner, interior on the
    /// left: south, east, north, west.
    pub(crate) fn room(&mut self, r: [f32; 4], h: f32, inner: Surf, outer: Surf) -> [WallId; 4] {
        let [x0, y0, x1, y1] = r;
        [
            self.wall([x0, y0], [x1, y0], 0.0, h, inner, outer),
            self.wall([x1, y0], [x1, y1], 0.0, h, inner, outer),
            self.wall([x1, y1], [x0, y1], 0.0, h, inner, outer),
            self.wall([x0, y1], [x0, y0], 0.0, h, inner, outer),
        ]
    }

    pub(crate) fn set_wall_surface(&mut self, w: WallId, side: Side, s: Surf) {
        if let Some(wall) = self.world.walls.get_mut(w.0) {
            wall.surf[if side == Side::Left { 0 } else { 1 }] = s;
        }
    }

    pub(crate) fn wall_len(&self, w: WallId) -> f32 {
        self.world.walls.get(w.0).map_or(0.0, |w| w.len)
    }

    /// A picture `w_m` × `h_m` on one side of a wall, spanning `u0 .. u0 + w_m` metres along
    /// the wall from its start `a`, its bottom at `z0`.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn decal(
        &mut self,
        w: WallId,
        side: Side,
        u0: f32,
        z0: f32,
        w_m: f32,
        h_m: f32,
        t: Tex,
    ) {
        let mut surf = self.fitted(t, w_m, h_m);
        let Some(wall) = self.world.walls.get_mut(w.0) else {
            return;
        };
        // Seen from the left of a→b, the viewer's left-to-right runs from b to a, so the
        // picture is read from its far edge backwards (negative scale) to appear unmirrored.
        let (x_ref, side) = match side {
            Side::Left => {
                surf.su = -surf.su;
                (u0 + w_m, 0)
            }
            Side::Right => (u0, 1),
        };
        wall.decals.push(Decal {
            u0,
            u1: u0 + w_m,
            x_ref,
            z0,
            z1: z0 + h_m,
            surf,
            side,
        });
    }

    /// An oriented box with the same surface on every side.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn block(
        &mut self,
        c: V2,
        w: f32,
        d: f32,
        angle: f32,
        z0: f32,
        z1: f32,
        sides: Surf,
        top: Surf,
    ) -> usize {
        let (sin, cos) = angle.sin_cos();
        self.world.blocks.push(Block {
            c,
            hx: w / 2.0,
            hy: d / 2.0,
            angle,
            cos,
            sin,
            z0,
            z1,
            faces: [sides; 4],
            top,
            bottom: sides,
            shade: [1.0; 4],
        });
        let id = self.world.blocks.len() - 1;
        if let Some(g) = self.group.and_then(|g| self.world.groups.get_mut(g)) {
            g.blocks.push(id);
        }
        id
    }

    /// Puts a picture over a whole face of a box (0 = +x, 1 = +y, 2 = −x, 3 = −y, local).
    pub(crate) fn block_face(&mut self, id: usize, face: usize, t: Tex) {
        let Some(b) = self.world.blocks.get(id) else {
            return;
        };
        let width = if face.is_multiple_of(2) {
            2.0 * b.hy
        } else {
            2.0 * b.hx
        };
        let height = b.z1 - b.z0;
        let s = self.fitted(t, width, height);
        if let Some(f) = self
            .world
            .blocks
            .get_mut(id)
            .and_then(|b| b.faces.get_mut(face))
        {
            *f = s;
        }
    }

    pub(crate) fn block_top_fitted(&mut self, id: usize, t: Tex) {
        let Some(b) = self.world.blocks.get(id) else {
            return;
        };
        let s = self.fitted(t, 2.0 * b.hx, 2.0 * b.hy);
        if let Some(b) = self.world.blocks.get_mut(id) {
            b.top = s;
        }
    }

    /// Objects added until [`Builder::end_movable`] move together between traversals.
    pub(crate) fn begin_movable(&mut self, label: &'static str) {
        self.world.groups.push(Group {
            label,
            ..Group::default()
        });
        self.group = Some(self.world.groups.len() - 1);
    }

    pub(crate) fn end_movable(&mut self) {
        self.group = None;
    }

    #[allow(clippy::too_many_arguments)]
    pub(crate) fn cylinder(
        &mut self,
        c: V2,
        r: f32,
        z0: f32,
        z1: f32,
        side: Surf,
        top: Surf,
        alpha: bool,
    ) -> usize {
        self.world.cylinders.push(Cylinder {
            c,
            r,
            z0,
            z1,
            side,
            top,
            bottom: side,
            alpha,
        });
        let id = self.world.cylinders.len() - 1;
        if let Some(g) = self.group.and_then(|g| self.world.groups.get_mut(g)) {
            g.cylinders.push(id);
        }
        id
    }

    pub(crate) fn lighting(&mut self, l: Lighting) {
        self.world.lighting = l;
    }

    pub(crate) fn finish(self) -> WorldSpec {
        let mut world = self.world;
        world.compute_shading();
        WorldSpec {
            specs: self.specs,
            world,
        }
    }
}
