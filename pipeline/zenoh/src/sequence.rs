//! Sequence numbers of camera frames, and the gaps between them: how a live consumer knows
//! which frames never reached it.
//!
//! Zenoh delivers reliably over a link, but not across a link that goes away: while a router
//! restarts, a publisher's samples go nowhere and `put` still succeeds. A consumer can only
//! notice from the samples themselves, so every frame it localises carries a position in its
//! source's stream:
//!
//! | carrier | sequence | source |
//! |---|---|---|
//! | larc `frames` messages (`larc node decode`) | the row's `frame_index` | its traversal |
//! | ROS 2 samples with an `rmw_zenoh`-style attachment (`larc replay` writes one) | the attachment's `sequence_number` | the key and the attachment's `source_gid` |
//! | ROS 2 samples without one (`zenoh-bridge-ros2dds`) | none: gaps cannot be seen | the key |
//!
//! The attachment is the key–value layout `rmw_zenoh` uses: a length-prefixed key followed by
//! its value, for `sequence_number` (i64, little endian), `source_timestamp` (i64, ns) and
//! `source_gid` (16 bytes, length-prefixed). [`read_attachment`] finds `sequence_number` and
//! `source_gid` by key and ignores anything else.

use std::collections::BTreeMap;

/// An attachment as `rmw_zenoh` writes it: `sequence_number`, `source_timestamp`, `source_gid`.
pub fn attachment(sequence: u64, source_timestamp_ns: i64, gid: &[u8; 16]) -> Vec<u8> {
    let mut out = Vec::with_capacity(64);
    let key = |out: &mut Vec<u8>, k: &str| {
        out.push(k.len() as u8);
        out.extend_from_slice(k.as_bytes());
    };
    key(&mut out, "sequence_number");
    out.extend_from_slice(&(sequence as i64).to_le_bytes());
    key(&mut out, "source_timestamp");
    out.extend_from_slice(&source_timestamp_ns.to_le_bytes());
    key(&mut out, "source_gid");
    out.push(16);
    out.extend_from_slice(gid);
    out
}

/// What an attachment says about a sample's place in its stream.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Stamp {
    pub sequence: u64,
    /// The publisher's id, when the attachment has one (two publishers on one key are two
    /// sources).
    pub gid: Option<[u8; 16]>,
}

/// Reads `sequence_number` (and `source_gid`) from an attachment in the layout of
/// [`attachment`]; `None` when the attachment has no readable sequence number.
pub fn read_attachment(bytes: &[u8]) -> Option<Stamp> {
    let (mut at, mut sequence, mut gid) = (0usize, None, None);
    while let Some(&len) = bytes.get(at) {
        let key = bytes.get(at + 1..at + 1 + usize::from(len))?;
        at += 1 + usize::from(len);
        match key {
            b"sequence_number" | b"source_timestamp" => {
                let v: [u8; 8] = bytes.get(at..at + 8)?.try_into().ok()?;
                at += 8;
                if key == b"sequence_number" {
                    sequence = u64::try_from(i64::from_le_bytes(v)).ok();
                }
            }
            b"source_gid" => {
                let n = usize::from(*bytes.get(at)?);
                let v = bytes.get(at + 1..at + 1 + n)?;
                at += 1 + n;
                gid = v.try_into().ok();
            }
            _ => return sequence.map(|sequence| Stamp { sequence, gid }),
        }
    }
    sequence.map(|sequence| Stamp { sequence, gid })
}

/// What arrived between a source's previous frame and this one.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Gap {
    /// Frames of the source whose sequence numbers were passed over: never received.
    pub missed: u64,
    /// The sequence started again below its last value (a restarted publisher).
    pub restarted: bool,
    /// The last sequence number seen before this frame, when there was one.
    pub after: Option<u64>,
}

/// The last sequence number of every source.
#[derive(Debug, Default)]
pub struct Sources {
    last: BTreeMap<String, u64>,
}

impl Sources {
    /// Records frame `sequence` of `source` and says how many frames of it were passed over
    /// since the last one (counting frames a consumer dropped on purpose too: see `localize`).
    pub fn observe(&mut self, source: &str, sequence: u64) -> Gap {
        let previous = self.last.insert(source.to_owned(), sequence);
        match previous {
            None => Gap::default(),
            Some(p) if sequence > p => Gap {
                missed: sequence - p - 1,
                restarted: false,
                after: Some(p),
            },
            Some(p) => Gap {
                missed: 0,
                restarted: true,
                after: Some(p),
            },
        }
    }
}

/// A source's name for messages: the key, and the publisher id when there is one.
pub fn source_name(key: &str, gid: Option<&[u8; 16]>) -> String {
    match gid {
        Some(g) => {
            let hex: String = g.iter().map(|b| format!("{b:02x}")).collect();
            format!("{key} (publisher {hex})")
        }
        None => key.to_owned(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn attachments_round_trip_and_unknown_layouts_are_none() {
        let gid = [7u8; 16];
        let a = attachment(41, 1_700_000_000_000_000_000, &gid);
        assert_eq!(
            read_attachment(&a),
            Some(Stamp {
                sequence: 41,
                gid: Some(gid)
            })
        );
        assert_eq!(read_attachment(&[]), None);
        assert_eq!(read_attachment(b"\x03abc"), None);
        assert_eq!(read_attachment(&a[..10]), None);
    }

    #[test]
    fn gaps_are_counted_per_source() {
        let mut s = Sources::default();
        assert_eq!(s.observe("a", 0).missed, 0);
        assert_eq!(s.observe("a", 1).missed, 0);
        assert_eq!(s.observe("b", 10).missed, 0);
        let g = s.observe("a", 5);
        assert_eq!((g.missed, g.after, g.restarted), (3, Some(1), false));
        assert!(s.observe("a", 0).restarted);
        assert_eq!(s.observe("b", 11).missed, 0);
    }
}
