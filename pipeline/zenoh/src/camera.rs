//! Camera images as they appear on Zenoh: larc frames messages, and ROS 2 image messages as
//! `rmw_zenoh` and `zenoh-bridge-ros2dds` carry them.
//!
//! | carrier | key expression | payload |
//! |---|---|---|
//! | `larc node decode` | `larc/<run>/frames/<traversal>/<shard>` | Arrow IPC `frames` message ([`crate::wire`]) |
//! | `rmw_zenoh` (ROS 2 Jazzy and later) | `<domain_id>/<topic>/<type>/<type hash>`, e.g. `0/camera/image/compressed/sensor_msgs::msg::dds_::CompressedImage_/RIHS01_…` | CDR with its 4-byte encapsulation header |
//! | `zenoh-bridge-ros2dds` | the topic without its leading slash, e.g. `camera/image/compressed` | CDR with its encapsulation header |
//!
//! The message type is read from an `rmw_zenoh` key. A bridge key does not say it, so a key
//! ending in `compressed` is tried as `sensor_msgs/msg/CompressedImage` first, anything else as
//! `sensor_msgs/msg/Image` first, and the other type second.

use larc_decode::{FramePlace, ImageSchema};
use larc_schemas::Table;
use larc_schemas::frames::{self, Frame};

use crate::wire::TableMessage;
use crate::{Error, Result};

/// Where a ROS 2 message came from, read off its key expression.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RosKey {
    /// The ROS topic, with its leading slash: `/camera/image/compressed`.
    pub topic: String,
    /// The message type when the key names it (`rmw_zenoh`).
    pub schema: Option<ImageSchema>,
    /// The ROS type name when the key names it, e.g. `sensor_msgs/msg/CompressedImage`.
    pub type_name: Option<String>,
    /// The ROS domain id (`rmw_zenoh`).
    pub domain: Option<u32>,
}

/// `sensor_msgs::msg::dds_::CompressedImage_` → `sensor_msgs/msg/CompressedImage`.
fn ros_type(dds: &str) -> Option<String> {
    let parts: Vec<&str> = dds.split("::").collect();
    match parts.as_slice() {
        [pkg, "msg", "dds_", name] => Some(format!("{pkg}/msg/{}", name.trim_end_matches('_'))),
        [pkg, "msg", name] => Some(format!("{pkg}/msg/{name}")),
        _ => None,
    }
}

/// Reads the topic and type of a ROS 2 message from its key expression.
pub fn parse_ros_key(key: &str) -> RosKey {
    let chunks: Vec<&str> = key.split('/').collect();
    if let Some(domain) = chunks.first().and_then(|c| c.parse::<u32>().ok())
        && let Some(t) = chunks
            .iter()
            .enumerate()
            .skip(2)
            .find(|(_, c)| c.contains("::msg::"))
            .map(|(i, _)| i)
    {
        let type_name = ros_type(chunks[t]);
        let schema = match type_name.as_deref() {
            Some("sensor_msgs/msg/CompressedImage") => Some(ImageSchema::Ros2CompressedImage),
            Some("sensor_msgs/msg/Image") => Some(ImageSchema::Ros2Image),
            _ => None,
        };
        return RosKey {
            topic: format!("/{}", chunks[1..t].join("/")),
            schema,
            type_name,
            domain: Some(domain),
        };
    }
    RosKey {
        topic: format!("/{key}"),
        schema: None,
        type_name: None,
        domain: None,
    }
}

/// Whether a payload is an Arrow IPC stream (larc's messages), by its continuation marker.
pub fn is_arrow(payload: &[u8]) -> bool {
    payload.starts_with(&[0xff, 0xff, 0xff, 0xff])
}

/// Whether a payload starts with a CDR encapsulation header (plain CDR, little or big endian).
pub fn is_cdr(payload: &[u8]) -> bool {
    matches!(payload, [0x00, 0x00 | 0x01, 0x00, 0x00, ..])
}

/// A ROS 2 image message decoded: its type and the image.
pub fn decode_ros(
    key: &RosKey,
    payload: &[u8],
) -> Result<(ImageSchema, larc_decode::DecodedImage)> {
    let order = match key.schema {
        Some(s) => vec![s],
        None if key.topic.ends_with("compressed") => {
            vec![ImageSchema::Ros2CompressedImage, ImageSchema::Ros2Image]
        }
        None => vec![ImageSchema::Ros2Image, ImageSchema::Ros2CompressedImage],
    };
    let mut errors = Vec::new();
    for s in order {
        match larc_decode::decode_message(s, payload) {
            Ok(d) => return Ok((s, d)),
            Err(e) => errors.push(format!("as {}: {e}", s.name())),
        }
    }
    Err(Error::NotRosImage {
        topic: key.topic.clone(),
        attempts: errors,
    })
}

/// The frames a sample carries: all rows of a larc frames message (none for its end-of-stream),
/// or the one image of a ROS 2 message, placed as frame `next_index` of traversal `traversal`
/// with `receive_ns` as its time when the message has no stamp.
pub fn frames_of(
    key: &str,
    payload: &[u8],
    traversal: &str,
    next_index: u32,
    receive_ns: i64,
) -> Result<Vec<Frame>> {
    if is_arrow(payload) {
        let m = TableMessage::decode(payload, key)?;
        if m.table != Table::Frames {
            return Err(Error::NotFrames {
                key: key.to_owned(),
                table: m.table,
            });
        }
        let mut out = Vec::new();
        for b in &m.batches {
            out.extend(frames::from_batch(b, key)?);
        }
        return Ok(out);
    }
    let ros = parse_ros_key(key);
    let (_, image) = decode_ros(&ros, payload).map_err(|e| Error::RosSample {
        key: key.to_owned(),
        source: Box::new(e),
    })?;
    Ok(vec![image.into_frame(FramePlace {
        traversal: traversal.to_owned(),
        frame_index: next_index,
        fallback_time_ns: receive_ns,
        source: key.to_owned(),
        topic: Some(ros.topic),
        message_index: u64::from(next_index),
    })])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rmw_zenoh_and_bridge_keys() {
        let k = parse_ros_key(
            "0/camera/image/compressed/sensor_msgs::msg::dds_::CompressedImage_/RIHS01_abc",
        );
        assert_eq!(k.topic, "/camera/image/compressed");
        assert_eq!(k.schema, Some(ImageSchema::Ros2CompressedImage));
        assert_eq!(k.domain, Some(0));
        let k = parse_ros_key("7/cam/sensor_msgs::msg::dds_::Image_/TypeHashNotSupported");
        assert_eq!(k.topic, "/cam");
        assert_eq!(k.schema, Some(ImageSchema::Ros2Image));
        let k = parse_ros_key("camera/image/compressed");
        assert_eq!(k.topic, "/camera/image/compressed");
        assert_eq!(k.schema, None);
        assert_eq!(
            parse_ros_key("0/chatter/std_msgs::msg::dds_::String_/h").schema,
            None
        );
    }

    #[test]
    fn payload_kinds() {
        assert!(is_cdr(&[0, 1, 0, 0, 9]));
        assert!(!is_cdr(&[0xff, 0xd8, 0xff]));
        assert!(is_arrow(&[0xff, 0xff, 0xff, 0xff, 1]));
    }
}
