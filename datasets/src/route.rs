//! Routes: a smooth centreline, the camera poses of one traversal along it, and the ground
//! truth that follows from the poses.
//!
//! A traversal of thesis §4.2 is the robot driven "along approximately identical routes": the
//! same centreline, each time with its own lateral offset, speed profile and heading wobble,
//! so frame counts differ. Every frame remembers the centreline arc length `s` it was taken
//! at; two frames of different traversals show the same place when their `s` are close.

use crate::render::Pose;
use crate::rng::Rng;
use crate::world::V2;

/// A polyline with rounded corners, densely resampled, with cumulative arc length.
#[derive(Clone, Debug)]
pub(crate) struct Path {
    pts: Vec<V2>,
    s: Vec<f32>,
}

impl Path {
    /// Waypoints joined by straight legs and corners rounded with radius `radius` (smaller
    /// where the legs are short).
    pub(crate) fn rounded(waypoints: &[V2], radius: f32) -> Path {
        let mut dense: Vec<V2> = Vec::new();
        let n = waypoints.len();
        if n == 0 {
            return Path {
                pts: vec![[0.0, 0.0]],
                s: vec![0.0],
            };
        }
        let mut corners: Vec<(V2, V2, V2)> = Vec::new();
        for i in 1..n.saturating_sub(1) {
            let (a, b, c) = (waypoints[i - 1], waypoints[i], waypoints[i + 1]);
            let l1 = dist(a, b);
            let l2 = dist(b, c);
            let u1 = [(b[0] - a[0]) / l1, (b[1] - a[1]) / l1];
            let u2 = [(c[0] - b[0]) / l2, (c[1] - b[1]) / l2];
            let cos = (u1[0] * u2[0] + u1[1] * u2[1]).clamp(-1.0, 1.0);
            let theta = cos.acos();
            let tl = (radius * (theta / 2.0).tan()).min(0.45 * l1.min(l2));
            corners.push((
                [b[0] - u1[0] * tl, b[1] - u1[1] * tl],
                b,
                [b[0] + u2[0] * tl, b[1] + u2[1] * tl],
            ));
        }
        let mut prev = waypoints[0];
        for (p1, b, p2) in &corners {
            push_line(&mut dense, prev, *p1);
            for k in 1..=24 {
                let t = k as f32 / 24.0;
                let m = 1.0 - t;
                dense.push([
                    m * m * p1[0] + 2.0 * m * t * b[0] + t * t * p2[0],
                    m * m * p1[1] + 2.0 * m * t * b[1] + t * t * p2[1],
                ]);
            }
            prev = *p2;
        }
        push_line(&mut dense, prev, waypoints[n - 1]);
        let mut s = Vec::with_capacity(dense.len());
        let mut acc = 0.0;
        for i in 0..dense.len() {
            if i > 0 {
                acc += dist(dense[i - 1], dense[i]);
            }
            s.push(acc);
        }
        Path { pts: dense, s }
    }

    pub(crate) fn length(&self) -> f32 {
        self.s.last().copied().unwrap_or(0.0)
    }

    /// Point and unit tangent at arc length `s` (clamped to the path).
    pub(crate) fn at(&self, s: f32) -> (V2, V2) {
        let s = s.clamp(0.0, self.length());
        let i = self
            .s
            .partition_point(|&x| x <= s)
            .clamp(1, self.s.len().max(2) - 1);
        let (Some(&a), Some(&b)) = (self.pts.get(i - 1), self.pts.get(i)) else {
            let p = self.pts.first().copied().unwrap_or([0.0, 0.0]);
            return (p, [1.0, 0.0]);
        };
        let seg = (self.s[i] - self.s[i - 1]).max(1e-6);
        let t = ((s - self.s[i - 1]) / seg).clamp(0.0, 1.0);
        let l = dist(a, b).max(1e-6);
        (
            [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t],
            [(b[0] - a[0]) / l, (b[1] - a[1]) / l],
        )
    }

    /// The point `lateral` metres to the left of the centreline at arc length `s`.
    pub(crate) fn beside(&self, s: f32, lateral: f32) -> V2 {
        let (p, t) = self.at(s);
        [p[0] - t[1] * lateral, p[1] + t[0] * lateral]
    }

    /// Heading (radians) of the centreline at `s`, looking slightly ahead as a driver does.
    pub(crate) fn heading(&self, s: f32) -> f32 {
        let (a, _) = self.at(s - 0.2);
        let (b, _) = self.at(s + 0.6);
        (b[1] - a[1]).atan2(b[0] - a[0])
    }

    /// Whether `p` is within `r` of the centreline.
    pub(crate) fn within(&self, p: V2, r: f32) -> bool {
        const CHUNK: usize = 32;
        for (k, chunk) in self.pts.chunks(CHUNK).enumerate() {
            let start = k * CHUNK;
            let (Some(first), Some(last)) = (chunk.first(), chunk.last()) else {
                continue;
            };
            let c = [(first[0] + last[0]) / 2.0, (first[1] + last[1]) / 2.0];
            // Every point of the chunk (and the joint to the next one) lies within half the
            // chunk's arc length, plus a step, of its chord's middle.
            let end = (start + chunk.len()).min(self.s.len() - 1);
            let half = (self.s[end] - self.s[start]) / 2.0 + 0.1;
            if dist(p, c) - half > r {
                continue;
            }
            let joint = self.pts.get(start + chunk.len()).map(|n| (*last, *n));
            if chunk
                .windows(2)
                .map(|w| (w[0], w[1]))
                .chain(joint)
                .any(|(a, b)| seg_dist(p, a, b) <= r)
            {
                return true;
            }
        }
        false
    }

    /// Distance from `p` to the centreline.
    pub(crate) fn distance(&self, p: V2) -> f32 {
        let mut best = f32::MAX;
        // Chunks of the dense polyline with a bounding circle each, so far chunks are skipped.
        for chunk in self.pts.chunks(32) {
            let (Some(first), Some(last)) = (chunk.first(), chunk.last()) else {
                continue;
            };
            let c = [(first[0] + last[0]) / 2.0, (first[1] + last[1]) / 2.0];
            let r = chunk.iter().map(|q| dist(*q, c)).fold(0.0f32, f32::max);
            if dist(p, c) - r > best {
                continue;
            }
            for w in chunk.windows(2) {
                best = best.min(seg_dist(p, w[0], w[1]));
            }
        }
        // Joints between chunks.
        for k in (32..self.pts.len()).step_by(32) {
            best = best.min(seg_dist(p, self.pts[k - 1], self.pts[k]));
        }
        best
    }
}

fn dist(a: V2, b: V2) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

fn seg_dist(p: V2, a: V2, b: V2) -> f32 {
    let e = [b[0] - a[0], b[1] - a[1]];
    let l2 = (e[0] * e[0] + e[1] * e[1]).max(1e-12);
    let t = (((p[0] - a[0]) * e[0] + (p[1] - a[1]) * e[1]) / l2).clamp(0.0, 1.0);
    dist(p, [a[0] + t * e[0], a[1] + t * e[1]])
}

fn push_line(out: &mut Vec<V2>, a: V2, b: V2) {
    let n = ((dist(a, b) / 0.05).ceil() as usize).max(1);
    let start = if out.is_empty() { 0 } else { 1 };
    for k in start..=n {
        let t = k as f32 / n as f32;
        out.push([a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t]);
    }
}

/// How one traversal drives the route.
#[derive(Clone, Debug)]
pub(crate) struct Drive {
    /// Mean lateral offset from the centreline, metres (left positive).
    pub(crate) offset_m: f32,
    /// Mean advance per frame, metres.
    pub(crate) step_m: f32,
    /// Relative amplitude of the speed variation.
    pub(crate) speed_wave: f32,
    /// Frames per speed-variation period.
    pub(crate) wave_frames: f32,
    /// A stop: at this arc length the robot stands still for this many frames.
    pub(crate) pause: Option<(f32, usize)>,
    pub(crate) seed: u64,
}

/// One frame of a traversal: the camera pose and the centreline arc length it was taken at.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RouteFrame {
    pub pose: Pose,
    /// Arc length along the route's centreline, metres.
    pub s_m: f32,
}

/// The frames of one traversal, from 0.3 m after the start to 0.3 m before the end.
pub(crate) fn drive(path: &Path, d: &Drive) -> Vec<RouteFrame> {
    let mut rng = Rng::new(d.seed);
    let phase_lat = rng.range(0.0, std::f32::consts::TAU);
    let phase_head = rng.range(0.0, std::f32::consts::TAU);
    let phase_speed = rng.range(0.0, std::f32::consts::TAU);
    let end = path.length() - 0.3;
    let mut s = 0.3f32;
    let mut k = 0usize;
    let mut out = Vec::new();
    let mut paused = false;
    let step = d.step_m.max(0.01);
    while s <= end {
        let lateral = d.offset_m + 0.06 * (s * 0.45 + phase_lat).sin();
        let p = path.beside(s, lateral);
        let heading = path.heading(s) + 0.025 * (k as f32 * 0.31 + phase_head).sin();
        out.push(RouteFrame {
            pose: Pose {
                x: p[0],
                y: p[1],
                heading,
            },
            s_m: s,
        });
        if let Some((at, frames)) = d.pause
            && !paused
            && s >= at
        {
            paused = true;
            for j in 0..frames {
                let heading =
                    path.heading(s) + 0.025 * ((k + j + 1) as f32 * 0.31 + phase_head).sin();
                out.push(RouteFrame {
                    pose: Pose {
                        x: p[0],
                        y: p[1],
                        heading,
                    },
                    s_m: s,
                });
            }
            k += frames;
        }
        let wave = 1.0
            + d.speed_wave
                * (std::f32::consts::TAU * k as f32 / d.wave_frames.max(2.0) + phase_speed).sin();
        s += step * wave.max(0.2);
        k += 1;
    }
    out
}

/// For each query frame, the reference frames within `tolerance_m` of it along the route,
/// always including the nearest one (thesis §4.2 ground truth from known poses).
pub(crate) fn match_frames(
    query: &[RouteFrame],
    reference: &[RouteFrame],
    tolerance_m: f32,
) -> Vec<(u32, Vec<u32>)> {
    query
        .iter()
        .enumerate()
        .map(|(qi, q)| {
            let mut nearest = None;
            let mut best = f32::MAX;
            let mut refs = Vec::new();
            for (ri, r) in reference.iter().enumerate() {
                let d = (r.s_m - q.s_m).abs();
                if d < best {
                    best = d;
                    nearest = Some(ri as u32);
                }
                if d <= tolerance_m {
                    refs.push(ri as u32);
                }
            }
            if let Some(n) = nearest
                && !refs.contains(&n)
            {
                refs.push(n);
                refs.sort_unstable();
            }
            (qi as u32, refs)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rounded_path_has_the_legs_length_minus_corner_cuts() {
        let p = Path::rounded(&[[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]], 1.0);
        let l = p.length();
        // A quarter-turn fillet of radius 1 saves 2 − π/2 ≈ 0.43 m (the Bézier is close to it).
        assert!((l - 19.57).abs() < 0.1, "{l}");
        let (a, t) = p.at(5.0);
        assert!((a[0] - 5.0).abs() < 1e-3 && a[1].abs() < 1e-3 && (t[0] - 1.0).abs() < 1e-3);
        let b = p.beside(5.0, 0.5);
        assert!((b[1] - 0.5).abs() < 1e-3, "{b:?}");
        assert!(p.distance([5.0, 2.0]) > 1.99);
    }

    #[test]
    fn within_agrees_with_distance() {
        let p = Path::rounded(
            &[
                [3.0, 3.0],
                [12.0, 4.0],
                [18.0, 9.0],
                [17.0, 15.0],
                [24.0, 19.0],
            ],
            2.0,
        );
        let mut rng = Rng::new(4);
        for _ in 0..3000 {
            let q = [rng.range(0.0, 30.0), rng.range(0.0, 24.0)];
            let r = rng.range(0.1, 3.0);
            assert_eq!(p.within(q, r), p.distance(q) <= r, "{q:?} r {r}");
        }
    }

    #[test]
    fn traversals_differ_in_frame_count_and_match_by_arc_length() {
        let p = Path::rounded(&[[0.0, 0.0], [20.0, 0.0]], 1.0);
        let a = drive(
            &p,
            &Drive {
                offset_m: 0.0,
                step_m: 0.1,
                speed_wave: 0.2,
                wave_frames: 50.0,
                pause: None,
                seed: 1,
            },
        );
        let b = drive(
            &p,
            &Drive {
                offset_m: 0.2,
                step_m: 0.12,
                speed_wave: 0.2,
                wave_frames: 70.0,
                pause: Some((8.0, 5)),
                seed: 2,
            },
        );
        assert_ne!(a.len(), b.len());
        let gt = match_frames(&b, &a, 0.3);
        assert_eq!(gt.len(), b.len());
        for (q, refs) in &gt {
            let qs = b[*q as usize].s_m;
            assert!(!refs.is_empty());
            for r in refs {
                assert!((a[*r as usize].s_m - qs).abs() <= 0.3 + 0.2);
            }
        }
    }
}
