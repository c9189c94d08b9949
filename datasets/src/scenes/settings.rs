//! The three settings of the route experiment (thesis §4.2): computer labs, faculty offices and
//! a garden, each with the centreline of its route. The notable places of thesis §4.3 are
//! here: the entrance to the computer lab, the cabinet with stickers and the garden benches.

use std::f32::consts::{FRAC_PI_2, PI};

use super::*;
use crate::route::Path;
use crate::world::{Lighting, WorldSpec};

pub(crate) const SETTINGS: [&str; 3] = ["lab", "offices", "garden"];

/// Builds setting `index` (0..3) and its route's waypoints.
pub(crate) fn setting(index: usize) -> (WorldSpec, Vec<V2>) {
    match index {
        0 => lab(),
        1 => offices(),
        _ => garden(),
    }
}

/// A corridor and, through its north wall, a computer lab with three rows of desks. The route
/// walks the corridor, enters the lab and goes up the middle aisle, along the front and back
/// down the west aisle.
fn lab() -> (WorldSpec, Vec<V2>) {
    let corridor_floor = Tex::Tiles {
        a: [205, 200, 190],
        b: [180, 175, 165],
        grout: [140, 135, 128],
        n: 4,
        seed: 40,
    };
    let mut b = Builder::new("lab", true, [-0.5, -0.5, 16.5, 13.0], corridor_floor);
    b.ceiling(2.7, Tex::Ceiling);
    b.floor_rect(
        [4.0, 2.4, 16.0, 12.4],
        Tex::Carpet {
            rgb: [85, 95, 110],
            seed: 41,
        },
    );
    let cw = b.tiled(Tex::Paint {
        rgb: [205, 205, 195],
        seed: 42,
    });
    let lw = b.tiled(Tex::Paint {
        rgb: [225, 218, 200],
        seed: 43,
    });
    let h = 2.7;
    // Corridor.
    let south = b.wall([0.0, 0.0], [16.0, 0.0], 0.0, h, cw, cw);
    let west_end = b.wall([0.0, 2.4], [0.0, 0.0], 0.0, h, cw, cw);
    let east_end = b.wall([16.0, 0.0], [16.0, 2.4], 0.0, h, cw, cw);
    let n_east = b.wall([16.0, 2.4], [11.6, 2.4], 0.0, h, cw, lw);
    let lintel = b.wall([11.6, 2.4], [10.0, 2.4], 2.2, h, cw, lw);
    let n_west = b.wall([10.0, 2.4], [0.0, 2.4], 0.0, h, cw, lw);
    // Lab.
    let lab_e = b.wall([16.0, 2.4], [16.0, 12.4], 0.0, h, lw, lw);
    let lab_n = b.wall([16.0, 12.4], [4.0, 12.4], 0.0, h, lw, lw);
    let lab_w = b.wall([4.0, 12.4], [4.0, 2.4], 0.0, h, lw, lw);

    // Corridor furnishings (the corridor is on the left of every corridor wall).
    for (k, u) in [2.0f32, 6.5, 13.0].iter().enumerate() {
        door(&mut b, south, Side::Left, *u);
        b.decal(
            south,
            Side::Left,
            u - 0.45,
            1.45,
            0.3,
            0.12,
            Tex::NamePlate {
                seed: 400 + k as u32,
            },
        );
    }
    poster(&mut b, south, Side::Left, 4.0, 1.2, 0.85, 4001);
    poster(&mut b, south, Side::Left, 9.0, 1.2, 0.85, 4002);
    notice(&mut b, south, Side::Left, 10.5, 4003);
    fire_point(&mut b, south, Side::Left, 8.1, [8.2, 0.14]);
    outlet(&mut b, south, Side::Left, 5.0);
    outlet(&mut b, south, Side::Left, 12.0);
    window(&mut b, west_end, Side::Left, 0.5, 4004);
    door(&mut b, east_end, Side::Left, 0.75);
    poster(&mut b, n_east, Side::Left, 1.5, 1.2, 0.85, 4005);
    b.decal(lintel, Side::Left, 0.62, 2.3, 0.36, 0.18, Tex::ExitSign);
    // The entrance to the computer lab: its name plate and a big poster beside the doorway.
    b.decal(
        n_west,
        Side::Left,
        0.25,
        1.5,
        0.3,
        0.12,
        Tex::NamePlate { seed: 410 },
    );
    poster(&mut b, n_west, Side::Left, 0.75, 1.0, 1.3, 4006);
    door(&mut b, n_west, Side::Left, 7.0);
    let fountain = Tex::Metal {
        rgb: [190, 190, 192],
        seed: 44,
    };
    let f = b.tiled(fountain);
    b.block([15.0, 0.22], 0.4, 0.35, 0.0, 0.0, 0.9, f, f);

    // Lab walls, seen from inside (right of the corridor's north wall, left of the others).
    poster(&mut b, n_east, Side::Right, 1.5, 1.2, 0.85, 4007);
    poster(&mut b, n_west, Side::Right, 1.0, 1.2, 0.85, 4008);
    outlet(&mut b, n_west, Side::Right, 3.5);
    for (k, u) in [1.5f32, 4.5, 7.5].iter().enumerate() {
        window(&mut b, lab_e, Side::Left, *u, 4010 + k as u32);
    }
    whiteboard(&mut b, lab_n, Side::Left, 4.0, 4020);
    poster(&mut b, lab_n, Side::Left, 1.0, 1.2, 0.85, 4021);
    poster(&mut b, lab_n, Side::Left, 8.5, 1.2, 0.85, 4022);
    clock(&mut b, lab_n, Side::Left, 6.5);
    door(&mut b, lab_n, Side::Left, 10.5);
    poster(&mut b, lab_w, Side::Left, 5.5, 1.2, 0.85, 4023);
    outlet(&mut b, lab_w, Side::Left, 4.0);
    bookshelf(&mut b, [4.2, 10.5], 0.0, 4030, 1.0);
    bookshelf(&mut b, [4.2, 9.4], 0.0, 4031, 1.0);
    rack(&mut b, [15.45, 11.85], PI, 4032);
    let printer = b.tiled(Tex::Metal {
        rgb: [215, 215, 210],
        seed: 45,
    });
    let pid = b.block([5.2, 2.9], 0.6, 0.5, 0.0, 0.0, 1.0, printer, printer);
    b.block_top_fitted(
        pid,
        Tex::DeskTop {
            rgb: [200, 200, 200],
            seed: 4033,
        },
    );
    // Three rows of desks facing the whiteboard (users look north, monitors on the north edge).
    let mut screen = 4100;
    for (r, y) in [5.0f32, 7.6, 10.2].iter().enumerate() {
        for x in [6.4f32, 7.85, 9.3, 12.3, 13.75] {
            screen += 1;
            workstation(
                &mut b,
                [x, *y],
                -FRAC_PI_2,
                4200 + screen,
                Some(if r == 1 { 4100 + (screen % 3) } else { screen }),
            );
        }
    }
    plant(&mut b, [15.4, 3.0], 0.4);
    plant(&mut b, [12.0, 12.0], 0.4);
    bin(&mut b, [10.05, 4.1]);
    bin(&mut b, [15.7, 6.3]);
    b.lighting(Lighting {
        brightness: 1.0,
        colour_temperature_k: 5800.0,
        light_angle: 0.9,
    });
    let route = vec![
        [1.0, 1.2],
        [10.8, 1.2],
        [10.8, 11.3],
        [5.0, 11.3],
        [5.0, 4.0],
    ];
    (b.finish(), route)
}

/// An L-shaped corridor of faculty offices with closed doors and name plates, two open offices,
/// notice boards, and the cabinet with stickers at the corner.
fn offices() -> (WorldSpec, Vec<V2>) {
    let floor = Tex::Terrazzo {
        rgb: [160, 150, 135],
        seed: 50,
    };
    let mut b = Builder::new("offices", true, [-0.5, -0.5, 17.5, 10.5], floor);
    b.ceiling(2.6, Tex::Ceiling);
    let h = 2.6;
    let cw = b.tiled(Tex::Paint {
        rgb: [222, 212, 178],
        seed: 51,
    });
    let ow = b.tiled(Tex::Paint {
        rgb: [200, 215, 225],
        seed: 52,
    });
    b.floor_rect(
        [3.0, 2.2, 6.0, 5.2],
        Tex::Carpet {
            rgb: [120, 60, 55],
            seed: 53,
        },
    );
    b.floor_rect(
        [14.2, 5.0, 17.0, 8.0],
        Tex::Carpet {
            rgb: [60, 95, 70],
            seed: 54,
        },
    );
    let south = b.wall([0.0, 0.0], [14.2, 0.0], 0.0, h, cw, cw);
    let east_a = b.wall([14.2, 0.0], [14.2, 6.0], 0.0, h, cw, ow);
    let east_lintel = b.wall([14.2, 6.0], [14.2, 6.9], 2.1, h, cw, ow);
    let east_b = b.wall([14.2, 6.9], [14.2, 10.0], 0.0, h, cw, ow);
    let north_end = b.wall([14.2, 10.0], [11.6, 10.0], 0.0, h, cw, cw);
    let west_b = b.wall([11.6, 10.0], [11.6, 2.2], 0.0, h, cw, cw);
    let north_a1 = b.wall([11.6, 2.2], [5.4, 2.2], 0.0, h, cw, ow);
    b.wall([5.4, 2.2], [4.5, 2.2], 2.1, h, cw, ow);
    let north_a2 = b.wall([4.5, 2.2], [0.0, 2.2], 0.0, h, cw, ow);
    let west_end = b.wall([0.0, 2.2], [0.0, 0.0], 0.0, h, cw, cw);
    // Office 1 (north of the corridor) and office 2 (east of its second leg).
    let o1_e = b.wall([6.0, 2.2], [6.0, 5.2], 0.0, h, ow, ow);
    let o1_n = b.wall([6.0, 5.2], [3.0, 5.2], 0.0, h, ow, ow);
    let o1_w = b.wall([3.0, 5.2], [3.0, 2.2], 0.0, h, ow, ow);
    let o2_s = b.wall([14.2, 5.0], [17.0, 5.0], 0.0, h, ow, ow);
    let o2_e = b.wall([17.0, 5.0], [17.0, 8.0], 0.0, h, ow, ow);
    let o2_n = b.wall([17.0, 8.0], [14.2, 8.0], 0.0, h, ow, ow);

    let mut plate = 500;
    let mut office_door = |b: &mut Builder, w: WallId, u: f32| {
        door(b, w, Side::Left, u);
        plate += 1;
        b.decal(
            w,
            Side::Left,
            u - 0.4,
            1.45,
            0.3,
            0.12,
            Tex::NamePlate { seed: plate },
        );
    };
    for u in [0.8f32, 4.3, 7.8, 11.3] {
        office_door(&mut b, south, u + 0.5);
    }
    poster(&mut b, south, Side::Left, 2.5, 1.2, 0.85, 5001);
    poster(&mut b, south, Side::Left, 9.6, 1.2, 0.85, 5002);
    notice(&mut b, south, Side::Left, 5.95, 5003);
    fire_point(&mut b, south, Side::Left, 3.75, [3.9, 0.12]);
    outlet(&mut b, south, Side::Left, 7.3);
    let cooler = b.tiled(Tex::Paint {
        rgb: [120, 170, 220],
        seed: 55,
    });
    let white = b.tiled(Tex::Paint {
        rgb: [240, 240, 240],
        seed: 56,
    });
    b.cylinder([10.6, 0.25], 0.17, 0.0, 1.3, cooler, white, false);
    for u in [0.8f32, 3.8] {
        office_door(&mut b, north_a1, u + 0.5);
    }
    let printer = b.tiled(Tex::Metal {
        rgb: [215, 215, 210],
        seed: 45,
    });
    let pid = b.block([8.5, 1.95], 0.6, 0.45, 0.0, 0.0, 1.0, printer, printer);
    b.block_top_fitted(
        pid,
        Tex::DeskTop {
            rgb: [200, 200, 200],
            seed: 5033,
        },
    );
    poster(&mut b, north_a1, Side::Left, 4.2, 1.3, 0.7, 5004);
    office_door(&mut b, north_a2, 2.3 + 0.3);
    bin(&mut b, [3.4, 2.0]);
    door(&mut b, west_end, Side::Left, 0.65);
    b.decal(west_end, Side::Left, 0.92, 2.2, 0.36, 0.18, Tex::ExitSign);
    for u in [1.2f32, 4.6] {
        office_door(&mut b, west_b, u + 0.5);
    }
    poster(&mut b, west_b, Side::Left, 3.1, 1.2, 0.85, 5005);
    // The cabinet with stickers, in the corner the route turns at.
    sticker_cabinet(&mut b, [13.93, 0.6], PI, 5006);
    poster(&mut b, east_a, Side::Left, 2.6, 1.2, 0.85, 5007);
    notice(&mut b, east_a, Side::Left, 3.9, 5008);
    poster(&mut b, east_b, Side::Left, 1.0, 1.2, 0.85, 5009);
    clock(&mut b, east_lintel, Side::Left, 0.3);
    window(&mut b, north_end, Side::Left, 0.6, 5010);
    plant(&mut b, [13.85, 9.65], 0.3);
    plant(&mut b, [11.95, 9.65], 0.3);
    // Office 1 interior.
    workstation(&mut b, [4.5, 4.45], -FRAC_PI_2, 5101, Some(5102));
    bookshelf(&mut b, [3.2, 3.4], 0.0, 5103, 1.0);
    window(&mut b, o1_n, Side::Left, 0.8, 5104);
    poster(&mut b, o1_e, Side::Left, 1.2, 1.2, 0.85, 5105);
    poster(&mut b, o1_w, Side::Left, 1.9, 1.2, 0.85, 5106);
    // Office 2 interior.
    workstation(&mut b, [16.6, 6.5], PI, 5201, Some(5202));
    bookshelf(&mut b, [15.6, 7.8], -FRAC_PI_2, 5203, 1.0);
    window(&mut b, o2_e, Side::Left, 0.8, 5204);
    poster(&mut b, o2_s, Side::Left, 0.5, 1.2, 0.85, 5205);
    poster(&mut b, o2_n, Side::Left, 1.8, 1.2, 0.85, 5206);
    b.lighting(Lighting {
        brightness: 1.0,
        colour_temperature_k: 4500.0,
        light_angle: 2.1,
    });
    let route = vec![[0.8, 1.1], [12.9, 1.1], [12.9, 9.2]];
    (b.finish(), route)
}

/// A garden between hedges in front of a brick building: a gravel path with benches, trees,
/// flower beds, lamp posts and a fountain, under the sky with a tree line in the distance.
fn garden() -> (WorldSpec, Vec<V2>) {
    let route: Vec<V2> = vec![
        [3.0, 3.0],
        [12.0, 4.0],
        [18.0, 9.0],
        [17.0, 15.0],
        [24.0, 19.0],
        [27.5, 20.5],
    ];
    let path = Path::rounded(&route, 2.0);
    let mut b = Builder::new(
        "garden",
        false,
        [-1.0, -1.0, 31.0, 25.0],
        Tex::Grass { seed: 60 },
    );
    b.sky(Tex::Sky { seed: 61 });
    let fountain_c = [20.8, 13.0];
    {
        let p = path.clone();
        b.floor_where(Tex::Gravel { seed: 62 }, move |x, y| {
            p.within([x, y], 1.1) || (x - fountain_c[0]).hypot(y - fountain_c[1]) < 2.6
        });
    }
    let hedge = b.tiled(HEDGE);
    let facade = b.tiled(Tex::Facade { seed: 63 });
    b.wall([0.0, 0.0], [30.0, 0.0], 0.0, 2.2, hedge, hedge);
    b.wall([30.0, 0.0], [30.0, 24.0], 0.0, 2.2, hedge, hedge);
    let building = b.wall([30.0, 24.0], [0.0, 24.0], 0.0, 7.0, facade, facade);
    b.wall([0.0, 24.0], [0.0, 0.0], 0.0, 2.2, hedge, hedge);
    let entrance = Tex::Door { rgb: [90, 95, 105] };
    b.decal(building, Side::Left, 13.2, 0.0, 1.6, 2.4, entrance);
    b.decal(
        building,
        Side::Left,
        12.9,
        2.55,
        2.2,
        0.7,
        Tex::NamePlate { seed: 600 },
    );
    // Distant tree lines beyond the hedges.
    let far = b.fitted(Tex::TreeLine { seed: 64 }, 20.0, 9.0);
    b.wall([-20.0, -14.0], [50.0, -14.0], 0.0, 9.0, far, far);
    b.wall([45.0, -14.0], [45.0, 40.0], 0.0, 9.0, far, far);
    b.wall([-14.0, 40.0], [-14.0, -14.0], 0.0, 9.0, far, far);

    // Objects placed relative to the path: (arc length, lateral offset; left positive).
    let at = |s: f32, l: f32| path.beside(s, l);
    let facing_path =
        |s: f32, l: f32| path.heading(s) + if l > 0.0 { -FRAC_PI_2 } else { FRAC_PI_2 };
    // Benches, the notable places of the garden route.
    for (s, l) in [(5.0f32, 1.6f32), (13.5, -1.6), (21.0, 1.7), (29.0, -1.6)] {
        bench(&mut b, at(s, l), facing_path(s, l));
    }
    for (k, (s, l)) in [
        (2.0f32, 4.0f32),
        (7.5, -2.8),
        (11.0, 3.2),
        (16.5, 3.5),
        (19.0, -3.0),
        (24.0, -3.2),
        (26.5, 3.4),
        (31.0, 3.5),
        (9.0, 6.5),
        (23.0, 5.5),
    ]
    .iter()
    .enumerate()
    {
        tree(&mut b, at(*s, *l), k as u32);
    }
    for (s, l) in [(8.6f32, 1.5f32), (17.0, -1.5), (25.0, 1.5), (32.5, -1.5)] {
        lamp_post(&mut b, at(s, l));
    }
    for (k, (s, l)) in [(3.5f32, -2.4f32), (10.0, 2.5), (27.5, -2.6)]
        .iter()
        .enumerate()
    {
        let c = at(*s, *l);
        flower_bed(&mut b, c, path.heading(*s), k as u32);
    }
    // Low hedges lining part of the path.
    for (s0, s1, l) in [(14.5f32, 18.5f32, 1.7f32), (30.0, 33.0, 1.8)] {
        let a = at(s0, l);
        let c = at(s1, l);
        let mid = [(a[0] + c[0]) / 2.0, (a[1] + c[1]) / 2.0];
        let len = (c[0] - a[0]).hypot(c[1] - a[1]);
        let ang = (c[1] - a[1]).atan2(c[0] - a[0]);
        let hs = b.tiled(HEDGE);
        b.block(mid, len, 0.6, ang, 0.0, 1.0, hs, hs);
    }
    // The fountain with a statue on its plinth.
    let stone = b.tiled(Tex::Concrete {
        rgb: [190, 185, 175],
        seed: 65,
    });
    let water = b.tiled(Tex::Water { seed: 66 });
    b.cylinder(fountain_c, 1.2, 0.0, 0.5, stone, water, false);
    b.cylinder(fountain_c, 0.2, 0.5, 1.5, stone, stone, false);
    let bronze = b.tiled(Tex::Metal {
        rgb: [110, 80, 45],
        seed: 67,
    });
    b.cylinder(fountain_c, 0.12, 1.5, 2.1, bronze, bronze, false);
    // A sign board at the start and bins by two benches.
    let post = b.tiled(DARK);
    let sign_c = at(1.0, -1.6);
    b.cylinder(sign_c, 0.05, 0.0, 1.0, post, post, false);
    let board = b.block(sign_c, 1.0, 0.06, path.heading(1.0), 1.0, 1.7, post, post);
    b.block_face(board, 1, Tex::Poster { seed: 6001 });
    b.block_face(board, 3, Tex::Notice { seed: 6002 });
    bin(&mut b, at(6.3, 1.5));
    bin(&mut b, at(20.0, 1.6));
    b.lighting(Lighting {
        brightness: 1.0,
        colour_temperature_k: 6000.0,
        light_angle: 2.4,
    });
    (b.finish(), route)
}

/// A garden bench (slatted seat and back on two legs) facing `facing`; movable.
fn bench(b: &mut Builder, c: V2, facing: f32) {
    b.begin_movable("bench");
    let wood = Tex::Slats {
        rgb: [150, 100, 55],
    };
    let slat = b.fitted(wood, 0.5, 0.5);
    let iron = b.tiled(DARK);
    let a = facing - FRAC_PI_2;
    let along = dir(a);
    for k in [-0.65f32, 0.65] {
        b.block(add(c, along, k), 0.06, 0.45, a, 0.0, 0.44, iron, iron);
    }
    b.block(c, 1.6, 0.45, a, 0.4, 0.45, slat, slat);
    b.block(
        add(c, dir(facing), -0.22),
        1.6,
        0.05,
        a,
        0.5,
        0.9,
        slat,
        slat,
    );
    b.end_movable();
}

fn tree(b: &mut Builder, c: V2, k: u32) {
    let bark = b.tiled(Tex::Bark { seed: 70 + k % 3 });
    let leaves = b.fitted(
        Tex::Foliage {
            seed: 80 + k % 4,
            holes: true,
        },
        1.2,
        1.2,
    );
    let r = 1.2 + 0.15 * (k % 4) as f32;
    b.cylinder(c, 0.2, 0.0, 2.4, bark, bark, false);
    b.cylinder(c, r, 1.9, 4.6, leaves, leaves, true);
}

fn lamp_post(b: &mut Builder, c: V2) {
    let iron = b.tiled(DARK);
    let glass = b.tiled(Tex::Paint {
        rgb: [250, 245, 215],
        seed: 68,
    });
    b.cylinder(c, 0.06, 0.0, 3.0, iron, iron, false);
    b.cylinder(c, 0.18, 3.0, 3.45, glass, iron, false);
}

fn flower_bed(b: &mut Builder, c: V2, heading: f32, k: u32) {
    let side = b.tiled(Tex::Brick {
        brick: [140, 80, 60],
        mortar: [180, 175, 165],
        seed: 90,
    });
    let id = b.block(c, 2.4, 1.0, heading, 0.0, 0.35, side, side);
    b.block_top_fitted(id, Tex::Flowers { seed: 91 + k });
}
