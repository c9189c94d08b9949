//! The eight rooms of the kidnapping experiment (thesis §3.2, Figure 3.2), named after the
//! thesis' rooms, each with four panorama positions near its middle.

use std::f32::consts::{FRAC_PI_2, PI};

use super::*;
use crate::rng::Rng;
use crate::world::{Lighting, WorldSpec};

/// The rooms, in the thesis' order.
pub(crate) const ROOMS: [&str; 8] = [
    "robot_lab",
    "north_lab",
    "machine_room",
    "south_lab_lobby",
    "hp_lab",
    "south_lab",
    "systems_office",
    "lobby_2nd_floor",
];

/// Walls of a rectangular room: 0 south, 1 east, 2 north, 3 west; interior on their left.
struct Room {
    b: Builder,
    w: f32,
    d: f32,
    walls: [WallId; 4],
}

const S: usize = 0;
const E: usize = 1;
const N: usize = 2;
const W: usize = 3;

impl Room {
    fn new(name: &str, w: f32, d: f32, h: f32, wall: Tex, floor: Tex) -> Room {
        let mut b = Builder::new(name, true, [-0.5, -0.5, w + 0.5, d + 0.5], floor);
        b.ceiling(h, Tex::Ceiling);
        let inner = b.tiled(wall);
        let walls = b.room([0.0, 0.0, w, d], h, inner, inner);
        Room { b, w, d, walls }
    }

    /// Replaces one wall's inner material.
    fn wall_material(&mut self, wall: usize, t: Tex) {
        let s = self.b.tiled(t);
        let id = self.walls[wall];
        self.b.set_wall_surface(id, Side::Left, s);
    }

    /// The u0 (along a→b) of an interval starting at coordinate `p` (x for south/north walls,
    /// y for east/west ones) and `width` long.
    fn u0(&self, wall: usize, p: f32, width: f32) -> f32 {
        match wall {
            S | E => p,
            N => self.w - p - width,
            _ => self.d - p - width,
        }
    }

    /// The centre and facing of furniture `depth` deep standing against a wall at coordinate `p`.
    fn against(&self, wall: usize, p: f32, depth: f32) -> (V2, f32) {
        let off = depth / 2.0 + 0.02;
        match wall {
            S => ([p, off], FRAC_PI_2),
            E => ([self.w - off, p], PI),
            N => ([p, self.d - off], -FRAC_PI_2),
            _ => ([off, p], 0.0),
        }
    }

    fn door(&mut self, wall: usize, p: f32) {
        let u = self.u0(wall, p, 0.9);
        door(&mut self.b, self.walls[wall], Side::Left, u);
    }

    fn outlet(&mut self, wall: usize, p: f32) {
        let u = self.u0(wall, p, 0.08);
        outlet(&mut self.b, self.walls[wall], Side::Left, u);
    }

    fn poster(&mut self, wall: usize, p: f32, z0: f32, h: f32, seed: u32) {
        let u = self.u0(wall, p, 0.7 * h);
        poster(&mut self.b, self.walls[wall], Side::Left, u, z0, h, seed);
    }

    fn window(&mut self, wall: usize, p: f32, seed: u32) {
        let u = self.u0(wall, p, 1.4);
        window(&mut self.b, self.walls[wall], Side::Left, u, seed);
    }

    fn whiteboard(&mut self, wall: usize, p: f32, seed: u32) {
        let u = self.u0(wall, p, 1.8);
        whiteboard(&mut self.b, self.walls[wall], Side::Left, u, seed);
    }

    fn notice(&mut self, wall: usize, p: f32, seed: u32) {
        let u = self.u0(wall, p, 1.2);
        notice(&mut self.b, self.walls[wall], Side::Left, u, seed);
    }

    fn clock(&mut self, wall: usize, p: f32) {
        let u = self.u0(wall, p, 0.32);
        clock(&mut self.b, self.walls[wall], Side::Left, u);
    }

    fn picture(&mut self, wall: usize, p: f32, w: f32, h: f32, z0: f32, t: Tex) {
        let u = self.u0(wall, p, w);
        self.b.decal(self.walls[wall], Side::Left, u, z0, w, h, t);
    }

    fn fire_point(&mut self, wall: usize, p: f32) {
        let u = self.u0(wall, p, 0.2);
        let (foot, _) = self.against(wall, p + 0.1, 0.16);
        fire_point(&mut self.b, self.walls[wall], Side::Left, u, foot);
    }

    fn workstation(&mut self, wall: usize, p: f32, top_seed: u32, screen: Option<u32>) {
        let (c, f) = self.against(wall, p, 0.7);
        workstation(&mut self.b, c, f, top_seed, screen);
    }

    fn bookshelf(&mut self, wall: usize, p: f32, seed: u32, width: f32) {
        let (c, f) = self.against(wall, p, 0.35);
        bookshelf(&mut self.b, c, f, seed, width);
    }

    fn cabinet(&mut self, wall: usize, p: f32, rgb: [u8; 3]) {
        let (c, f) = self.against(wall, p, 0.6);
        cabinet(&mut self.b, c, f, rgb);
    }

    fn rack(&mut self, wall: usize, p: f32, seed: u32) {
        let (c, f) = self.against(wall, p, 1.0);
        rack(&mut self.b, c, f, seed);
    }

    fn sofa(&mut self, wall: usize, p: f32, rgb: [u8; 3], seed: u32) {
        let (c, f) = self.against(wall, p, 0.85);
        sofa(&mut self.b, c, f, rgb, seed);
    }

    /// Four panorama positions around the middle of the room, jittered.
    fn positions(&self, rng: &mut Rng) -> [V2; 4] {
        let (cx, cy) = (self.w / 2.0, self.d / 2.0);
        let (ox, oy) = (0.15 * self.w, 0.15 * self.d);
        // p0 and p1 are diagonal opposites, so that a two-position (small) set still spans the room.
        let corners = [(-1.0, -1.0), (1.0, 1.0), (1.0, -1.0), (-1.0, 1.0)];
        corners.map(|(sx, sy)| {
            [
                cx + sx * ox + rng.range(-0.1, 0.1),
                cy + sy * oy + rng.range(-0.1, 0.1),
            ]
        })
    }

    fn finish(mut self, lighting: Lighting) -> WorldSpec {
        self.b.lighting(lighting);
        self.b.finish()
    }
}

/// Builds room `index` (0..8) with its four panorama positions.
pub(crate) fn room(index: usize, seed: u64) -> (WorldSpec, [V2; 4]) {
    let mut rng = Rng::new(seed).fork(100 + index as u64);
    let light = |rng: &mut Rng, k: f32| Lighting {
        brightness: rng.range(0.95, 1.05),
        colour_temperature_k: k,
        light_angle: rng.range(0.0, std::f32::consts::TAU),
    };
    let carpet_grey = Tex::Carpet {
        rgb: [110, 110, 115],
        seed: 7,
    };
    match index {
        0 => {
            let mut r = Room::new(
                ROOMS[0],
                7.5,
                6.5,
                2.7,
                Tex::Paint {
                    rgb: [215, 200, 140],
                    seed: 101,
                },
                carpet_grey,
            );
            r.door(S, 1.0);
            r.outlet(S, 3.0);
            r.poster(S, 4.2, 1.2, 0.85, 1001);
            r.workstation(E, 2.0, 1101, None);
            r.workstation(E, 3.6, 1102, None);
            r.poster(E, 4.8, 1.1, 0.85, 1002);
            r.outlet(E, 1.0);
            r.outlet(E, 3.0);
            r.whiteboard(N, 2.0, 1201);
            r.clock(N, 4.9);
            r.poster(N, 5.6, 1.2, 0.85, 1003);
            r.bookshelf(W, 4.6, 1301, 1.0);
            r.cabinet(W, 3.3, [120, 125, 135]);
            r.poster(W, 1.1, 1.2, 0.85, 1004);
            r.fire_point(W, 2.0);
            r.poster(S, 5.6, 1.3, 0.5, 1005);
            r.notice(E, 1.5, 4002);
            r.poster(N, 0.5, 1.2, 0.85, 1006);
            r.picture(W, 5.5, 0.8, 0.6, 1.3, Tex::Painting { seed: 5001 });
            robot(&mut r.b, [6.3, 5.6]);
            plant(&mut r.b, [0.6, 0.6], 0.35);
            bin(&mut r.b, [7.1, 0.45]);
            let p = r.positions(&mut rng);
            let l = light(&mut rng, 5800.0);
            (r.finish(l), p)
        }
        1 => {
            let tiles = Tex::Tiles {
                a: [225, 225, 220],
                b: [200, 200, 195],
                grout: [160, 160, 155],
                n: 4,
                seed: 8,
            };
            let mut r = Room::new(
                ROOMS[1],
                8.0,
                6.0,
                2.7,
                Tex::Paint {
                    rgb: [170, 195, 215],
                    seed: 102,
                },
                tiles,
            );
            r.door(S, 5.8);
            r.outlet(S, 2.0);
            r.outlet(S, 4.5);
            r.poster(S, 1.0, 1.2, 0.85, 1011);
            r.window(N, 3.3, 2001);
            r.workstation(N, 1.0, 1111, Some(11));
            r.workstation(N, 2.45, 1112, Some(12));
            r.workstation(N, 6.0, 1113, Some(13));
            r.bookshelf(E, 1.5, 1311, 1.0);
            r.bookshelf(E, 2.6, 1312, 1.0);
            r.poster(E, 3.8, 1.2, 0.85, 1012);
            r.clock(E, 5.0);
            r.workstation(W, 3.5, 1114, Some(14));
            r.poster(W, 1.0, 1.2, 0.85, 1013);
            r.notice(S, 2.4, 4011);
            r.poster(N, 0.7, 1.35, 0.7, 1014);
            r.picture(W, 4.6, 0.8, 0.6, 1.3, Tex::Painting { seed: 5011 });
            plant(&mut r.b, [7.5, 5.5], 0.35);
            bin(&mut r.b, [0.4, 0.4]);
            let p = r.positions(&mut rng);
            let l = light(&mut rng, 6200.0);
            (r.finish(l), p)
        }
        2 => {
            let tiles = Tex::Tiles {
                a: [150, 152, 158],
                b: [140, 142, 148],
                grout: [90, 90, 95],
                n: 2,
                seed: 9,
            };
            let mut r = Room::new(
                ROOMS[2],
                6.5,
                6.0,
                3.0,
                Tex::Concrete {
                    rgb: [165, 165, 160],
                    seed: 103,
                },
                tiles,
            );
            for (k, x) in [1.0f32, 1.65, 2.3, 2.95].iter().enumerate() {
                r.rack(N, *x, 3001 + k as u32);
            }
            r.rack(E, 3.5, 3005);
            r.rack(E, 4.15, 3006);
            r.b.floor_rect([0.5, 4.7, 3.5, 4.9], Tex::Hazard);
            r.door(S, 4.8);
            r.cabinet(S, 1.5, [150, 150, 140]);
            r.outlet(S, 3.0);
            let (c, f) = r.against(W, 3.0, 0.5);
            air_unit(&mut r.b, c, f);
            r.poster(W, 1.0, 1.3, 0.7, 1021);
            r.fire_point(W, 4.5);
            r.poster(E, 1.2, 1.2, 0.85, 1022);
            r.outlet(E, 2.4);
            r.poster(S, 2.5, 1.2, 0.6, 1023);
            r.picture(
                S,
                0.3,
                0.6,
                0.8,
                1.0,
                Tex::Drawers {
                    rgb: [150, 150, 150],
                },
            );
            r.poster(W, 5.2, 1.2, 0.6, 1024);
            r.picture(
                E,
                5.0,
                0.6,
                0.8,
                1.0,
                Tex::Drawers {
                    rgb: [160, 160, 150],
                },
            );
            r.whiteboard(N, 4.2, 1204);
            let p = r.positions(&mut rng);
            let l = light(&mut rng, 6500.0);
            (r.finish(l), p)
        }
        3 => {
            let mut r = Room::new(
                ROOMS[3],
                7.0,
                7.0,
                2.7,
                Tex::Paint {
                    rgb: [225, 215, 190],
                    seed: 104,
                },
                Tex::Wood {
                    rgb: [150, 105, 60],
                    planks: 8,
                    seed: 10,
                },
            );
            r.wall_material(
                W,
                Tex::Brick {
                    brick: [150, 70, 50],
                    mortar: [190, 185, 175],
                    seed: 105,
                },
            );
            r.door(S, 2.8);
            r.outlet(S, 1.0);
            r.poster(S, 6.1, 1.2, 0.85, 1073);
            r.notice(E, 5.8, 4072);
            r.picture(S, 0.2, 0.8, 0.6, 1.3, Tex::Painting { seed: 5071 });
            r.door(E, 4.5);
            r.notice(E, 1.5, 4001);
            r.poster(N, 1.0, 1.3, 0.85, 1031);
            r.poster(N, 4.4, 1.3, 0.85, 1032);
            r.poster(N, 5.6, 1.3, 0.85, 1033);
            r.sofa(N, 3.3, [150, 40, 40], 31);
            r.bookshelf(W, 3.5, 1331, 1.2);
            r.poster(W, 5.4, 1.2, 0.85, 1034);
            r.clock(W, 1.8);
            r.poster(S, 4.5, 1.2, 0.85, 1035);
            r.picture(S, 0.8, 0.8, 0.6, 1.3, Tex::Painting { seed: 5031 });
            round_table(&mut r.b, [5.7, 5.7], 0.45);
            plant(&mut r.b, [0.5, 6.5], 0.4);
            plant(&mut r.b, [6.5, 0.5], 0.35);
            bin(&mut r.b, [6.6, 2.9]);
            let p = r.positions(&mut rng);
            let l = light(&mut rng, 4200.0);
            (r.finish(l), p)
        }
        4 => {
            let mut r = Room::new(
                ROOMS[4],
                7.0,
                6.0,
                2.7,
                Tex::Paint {
                    rgb: [190, 210, 180],
                    seed: 106,
                },
                carpet_grey,
            );
            r.workstation(E, 1.2, 1141, Some(11));
            r.workstation(E, 2.65, 1142, Some(12));
            r.workstation(E, 4.6, 1143, Some(15));
            r.whiteboard(N, 2.0, 1202);
            r.poster(N, 5.0, 1.2, 0.85, 1041);
            r.door(S, 1.2);
            r.outlet(S, 4.0);
            r.bookshelf(W, 3.0, 1341, 1.0);
            r.cabinet(W, 4.2, [120, 125, 135]);
            r.poster(S, 3.0, 1.2, 0.85, 1042);
            r.notice(S, 4.6, 4041);
            r.poster(W, 1.0, 1.2, 0.85, 1043);
            r.picture(W, 4.9, 0.8, 0.6, 1.3, Tex::Painting { seed: 5041 });
            r.poster(E, 3.4, 1.35, 0.7, 1044);
            plant(&mut r.b, [0.5, 5.5], 0.35);
            bin(&mut r.b, [3.0, 0.25]);
            let p = r.positions(&mut rng);
            let l = light(&mut rng, 5800.0);
            (r.finish(l), p)
        }
        5 => {
            let wall = Tex::Stripes {
                a: [205, 195, 170],
                b: [190, 180, 158],
                n: 8,
                seed: 107,
            };
            let mut r = Room::new(
                ROOMS[5],
                8.0,
                7.0,
                2.7,
                wall,
                Tex::Terrazzo {
                    rgb: [175, 170, 160],
                    seed: 11,
                },
            );
            r.workstation(W, 1.5, 1151, Some(21));
            r.workstation(W, 2.95, 1152, Some(22));
            r.workstation(W, 4.4, 1153, Some(23));
            r.whiteboard(N, 3.0, 1203);
            r.poster(N, 1.2, 1.2, 0.85, 1051);
            r.poster(N, 6.0, 1.2, 0.85, 1052);
            r.window(E, 1.0, 2051);
            r.window(E, 3.8, 2052);
            r.door(S, 5.5);
            r.outlet(S, 4.5);
            r.clock(S, 3.0);
            r.bookshelf(S, 1.5, 1351, 1.0);
            r.poster(W, 2.2, 1.35, 0.7, 1053);
            r.notice(W, 5.5, 4051);
            plant(&mut r.b, [7.5, 6.5], 0.35);
            bin(&mut r.b, [7.6, 3.1]);
            let p = r.positions(&mut rng);
            let l = light(&mut rng, 5200.0);
            (r.finish(l), p)
        }
        6 => {
            let wall = Tex::Wood {
                rgb: [150, 105, 65],
                planks: 6,
                seed: 108,
            };
            let mut r = Room::new(
                ROOMS[6],
                6.0,
                5.5,
                2.7,
                wall,
                Tex::Carpet {
                    rgb: [45, 55, 95],
                    seed: 12,
                },
            );
            r.window(N, 2.3, 2061);
            r.workstation(N, 1.0, 1161, Some(31));
            for y in [1.0f32, 1.55, 2.1] {
                r.cabinet(E, y, [170, 170, 165]);
            }
            r.picture(E, 3.2, 0.8, 0.6, 1.3, Tex::Painting { seed: 5061 });
            r.bookshelf(W, 1.5, 1361, 1.0);
            r.bookshelf(W, 2.55, 1362, 1.0);
            r.picture(W, 3.7, 0.8, 0.6, 1.3, Tex::Painting { seed: 5062 });
            r.door(S, 3.8);
            r.poster(S, 1.0, 1.2, 0.85, 1061);
            r.outlet(S, 2.5);
            r.poster(N, 4.3, 1.3, 0.6, 1062);
            plant(&mut r.b, [5.5, 5.0], 0.35);
            bin(&mut r.b, [5.3, 0.25]);
            let p = r.positions(&mut rng);
            let l = light(&mut rng, 3800.0);
            (r.finish(l), p)
        }
        _ => {
            let mut r = Room::new(
                ROOMS[7],
                8.5,
                7.5,
                2.7,
                Tex::Paint {
                    rgb: [235, 235, 228],
                    seed: 109,
                },
                Tex::Terrazzo {
                    rgb: [120, 115, 108],
                    seed: 13,
                },
            );
            r.window(N, 0.8, 2071);
            r.window(N, 3.5, 2072);
            r.window(N, 6.2, 2073);
            let lift = Tex::Metal {
                rgb: [175, 178, 182],
                seed: 25,
            };
            r.picture(E, 1.5, 1.2, 2.1, 0.0, lift);
            r.picture(E, 4.0, 1.2, 2.1, 0.0, lift);
            r.picture(E, 2.85, 0.08, 0.12, 1.1, Tex::Switch);
            r.picture(E, 5.35, 0.08, 0.12, 1.1, Tex::Switch);
            r.picture(W, 1.5, 1.0, 1.43, 1.0, Tex::Poster { seed: 1071 });
            r.picture(W, 4.5, 1.0, 1.43, 1.0, Tex::Poster { seed: 1072 });
            r.notice(W, 2.75, 4071);
            r.door(S, 2.0);
            r.door(S, 2.92);
            r.picture(S, 2.7, 0.36, 0.18, 2.2, Tex::ExitSign);
            r.outlet(S, 1.0);
            r.sofa(N, 4.25, [60, 90, 140], 32);
            r.sofa(S, 6.5, [60, 90, 140], 32);
            plant(&mut r.b, [0.5, 7.0], 0.4);
            plant(&mut r.b, [8.0, 7.0], 0.4);
            plant(&mut r.b, [8.0, 0.5], 0.35);
            bin(&mut r.b, [0.4, 0.4]);
            bin(&mut r.b, [8.2, 3.3]);
            let p = r.positions(&mut rng);
            let l = light(&mut rng, 5000.0);
            (r.finish(l), p)
        }
    }
}
