//! Frames into groups: the locations of an index or the queries of a score run.

use std::collections::{BTreeMap, HashMap};

use larc_schemas::TraversalCounts;
use larc_schemas::location_index::LocationSpan;

use crate::{Error, Grouping, Result};

/// Frame timestamps, `(traversal, frame_index) → timestamp_ns`, as the `frames` table has them.
/// Only the `time:S` grouping needs them.
pub type Timestamps = BTreeMap<(String, u32), i64>;

/// Groups of frames, in id order, and the group of every frame.
#[derive(Debug)]
pub(crate) struct Groups {
    pub spans: Vec<LocationSpan>,
    /// Frames per group (frame slots, whether or not they have words).
    pub images: Vec<u32>,
    /// Traversal → (group id of each frame slot).
    pub frame_group: HashMap<String, Vec<u32>>,
}

impl Groups {
    /// The group of each frame slot of `traversal`; `role` ("reference", "query") and `counts`
    /// word the error for a traversal without frames.
    pub fn frames_of(
        &self,
        traversal: &str,
        role: &'static str,
        counts: &TraversalCounts,
    ) -> Result<&[u32]> {
        self.frame_group
            .get(traversal)
            .map(Vec::as_slice)
            .ok_or_else(|| Error::UnknownTraversal {
                role,
                traversal: traversal.to_owned(),
                known: names(counts.keys()),
            })
    }
}

/// The group of frame `frame` of a traversal whose frame slots are `frames` (from
/// [`Groups::frames_of`]).
pub(crate) fn group_at(
    frames: &[u32],
    traversal: &str,
    frame: u32,
    role: &'static str,
) -> Result<u32> {
    frames
        .get(frame as usize)
        .copied()
        .ok_or_else(|| Error::FrameOutOfRange {
            role,
            traversal: traversal.to_owned(),
            frame,
            count: frames.len() as u32,
        })
}

/// The traversals in id order: `order` if given (it must name exactly the counted
/// traversals), else sorted by name.
pub(crate) fn traversal_order(counts: &TraversalCounts, order: &[String]) -> Result<Vec<String>> {
    if order.is_empty() {
        return Ok(counts.keys().cloned().collect());
    }
    if let Some(t) = order.iter().find(|t| !counts.contains_key(*t)) {
        return Err(Error::Order(format!(
            "`order` names traversal `{t}`, which has no frame count; counted: {}",
            names(counts.keys())
        )));
    }
    if let Some(t) = counts.keys().find(|t| !order.contains(t)) {
        return Err(Error::Order(format!(
            "traversal `{t}` has frames but is missing from `order` ({}); list every traversal or leave `order` empty",
            names(order.iter())
        )));
    }
    Ok(order.to_vec())
}

/// Groups the frame slots `0..count` of every traversal.
pub(crate) fn group_frames(
    counts: &TraversalCounts,
    timestamps: Option<&Timestamps>,
    grouping: Grouping,
    order: &[String],
) -> Result<Groups> {
    grouping.validate()?;
    let order = traversal_order(counts, order)?;
    let mut spans = Vec::new();
    let mut images = Vec::new();
    let mut frame_group = HashMap::new();
    for traversal in order {
        let count = counts.get(&traversal).copied().unwrap_or(0);
        // Group boundaries as the first frame of each group.
        let starts: Vec<u32> = match grouping {
            Grouping::Image => (0..count).collect(),
            Grouping::Group => {
                if count == 0 {
                    Vec::new()
                } else {
                    vec![0]
                }
            }
            Grouping::Window(n) => (0..count).step_by(n.max(1) as usize).collect(),
            Grouping::Time(seconds) => time_starts(&traversal, count, timestamps, seconds)?,
        };
        let mut groups = Vec::with_capacity(count as usize);
        for (k, &first) in starts.iter().enumerate() {
            let next = starts.get(k + 1).copied().unwrap_or(count);
            let id = u32::try_from(spans.len()).map_err(|_| Error::TooManyLocations)?;
            groups.extend(std::iter::repeat_n(id, (next - first) as usize));
            spans.push(LocationSpan {
                traversal: traversal.clone(),
                first_frame: first,
                last_frame: next - 1,
                label: (grouping == Grouping::Group).then(|| traversal.clone()),
            });
            images.push(next - first);
        }
        frame_group.insert(traversal, groups);
    }
    Ok(Groups {
        spans,
        images,
        frame_group,
    })
}

/// First frames of the `seconds`-long bins of one traversal, counted from its first frame.
fn time_starts(
    traversal: &str,
    count: u32,
    timestamps: Option<&Timestamps>,
    seconds: f64,
) -> Result<Vec<u32>> {
    if count == 0 {
        return Ok(Vec::new());
    }
    let Some(timestamps) = timestamps else {
        return Err(Error::Params {
            param: "grouping",
            problem: "time:S groups frames by timestamp, but no frame timestamps were given".into(),
        });
    };
    let key = |f: u32| (traversal.to_owned(), f);
    let mut stamps = timestamps.range(key(0)..=key(count - 1));
    let mut starts = Vec::new();
    let mut first_ns = 0i64;
    let mut previous: Option<(i64, i64)> = None;
    for frame in 0..count {
        let t = match stamps.next() {
            Some(((_, f), &t)) if *f == frame => t,
            _ => {
                return Err(Error::MissingTimestamp {
                    traversal: traversal.to_owned(),
                    frame,
                });
            }
        };
        if frame == 0 {
            first_ns = t;
        }
        // i128: a difference of two i64 nanosecond stamps can overflow i64.
        let bin = ((i128::from(t) - i128::from(first_ns)) as f64 / (seconds * 1e9)).floor() as i64;
        match previous {
            Some((prev_t, _)) if t < prev_t => {
                return Err(Error::TimestampsBackwards {
                    traversal: traversal.to_owned(),
                    frame,
                    timestamp_ns: t,
                    previous_ns: prev_t,
                });
            }
            Some((_, prev_bin)) if prev_bin == bin => {}
            _ => starts.push(frame),
        }
        previous = Some((t, bin));
    }
    Ok(starts)
}

pub(crate) fn names<'a>(items: impl Iterator<Item = &'a String>) -> String {
    let v: Vec<String> = items.map(|s| format!("`{s}`")).collect();
    if v.is_empty() {
        "none".to_owned()
    } else {
        v.join(", ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn counts(items: &[(&str, u32)]) -> TraversalCounts {
        items.iter().map(|(t, n)| ((*t).to_owned(), *n)).collect()
    }

    fn ranges(g: &Groups) -> Vec<(String, u32, u32)> {
        g.spans
            .iter()
            .map(|s| (s.traversal.clone(), s.first_frame, s.last_frame))
            .collect()
    }

    #[test]
    fn image_group_and_window() {
        let c = counts(&[("b", 3), ("a", 5)]);
        let g = group_frames(&c, None, Grouping::Image, &[]).unwrap();
        assert_eq!(g.spans.len(), 8);
        assert_eq!(g.spans[0].traversal, "a", "sorted by name");
        assert_eq!(g.frame_group["b"], vec![5, 6, 7]);

        let g = group_frames(&c, None, Grouping::Group, &["b".into(), "a".into()]).unwrap();
        assert_eq!(ranges(&g), vec![("b".into(), 0, 2), ("a".into(), 0, 4)]);
        assert_eq!(g.spans[0].label.as_deref(), Some("b"));
        assert_eq!(g.images, vec![3, 5]);

        let g = group_frames(&c, None, Grouping::Window(2), &[]).unwrap();
        assert_eq!(
            ranges(&g),
            vec![
                ("a".into(), 0, 1),
                ("a".into(), 2, 3),
                ("a".into(), 4, 4),
                ("b".into(), 0, 1),
                ("b".into(), 2, 2)
            ]
        );
        assert_eq!(g.frame_group["a"], vec![0, 0, 1, 1, 2]);
        assert_eq!(g.images, vec![2, 2, 1, 2, 1]);
    }

    #[test]
    fn order_must_name_every_traversal() {
        let c = counts(&[("a", 1), ("b", 1)]);
        let err = group_frames(&c, None, Grouping::Image, &["a".into()]).unwrap_err();
        assert!(err.to_string().contains("`b` has frames"), "{err}");
        let err = group_frames(
            &c,
            None,
            Grouping::Image,
            &["a".into(), "b".into(), "c".into()],
        )
        .unwrap_err();
        assert!(err.to_string().contains("`c`"), "{err}");
    }

    #[test]
    fn time_bins_from_first_frame() {
        let c = counts(&[("t", 6)]);
        // 0.0 s, 0.4 s, 0.99 s | 1.0 s | 2.5 s, 2.6 s
        let ns = [0, 400, 990, 1000, 2500, 2600].map(|ms: i64| ms * 1_000_000 + 7);
        let ts: Timestamps = ns
            .iter()
            .enumerate()
            .map(|(f, &t)| (("t".to_owned(), f as u32), t))
            .collect();
        let g = group_frames(&c, Some(&ts), Grouping::Time(1.0), &[]).unwrap();
        assert_eq!(
            ranges(&g),
            vec![("t".into(), 0, 2), ("t".into(), 3, 3), ("t".into(), 4, 5)]
        );
        let mut missing = ts.clone();
        missing.remove(&("t".to_owned(), 3));
        let err = group_frames(&c, Some(&missing), Grouping::Time(1.0), &[]).unwrap_err();
        assert!(err.to_string().contains("frame 3"), "{err}");
        let mut backwards = ts.clone();
        backwards.insert(("t".to_owned(), 4), 5);
        let err = group_frames(&c, Some(&backwards), Grouping::Time(1.0), &[]).unwrap_err();
        assert!(err.to_string().contains("earlier"), "{err}");
        assert!(group_frames(&c, None, Grouping::Time(1.0), &[]).is_err());
    }
}
