//! Which MCAP channels carry images, decided from their schema records.

use crate::ros2::{COMPRESSED_FIELDS, IMAGE_FIELDS, msg_fields};
use crate::{Error, Result};

/// An image message layout larc reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ImageSchema {
    /// `sensor_msgs/msg/CompressedImage`, CDR.
    Ros2CompressedImage,
    /// `sensor_msgs/msg/Image`, CDR.
    Ros2Image,
    /// `foxglove.CompressedImage`, protobuf.
    FoxgloveCompressedImage,
    /// `foxglove.RawImage`, protobuf.
    FoxgloveRawImage,
}

const SUPPORTED: &str = "sensor_msgs/msg/CompressedImage and sensor_msgs/msg/Image (ros2msg schema, cdr messages), foxglove.CompressedImage and foxglove.RawImage (protobuf)";

impl ImageSchema {
    /// The schema name as it appears in MCAP files.
    pub fn name(self) -> &'static str {
        match self {
            ImageSchema::Ros2CompressedImage => "sensor_msgs/msg/CompressedImage",
            ImageSchema::Ros2Image => "sensor_msgs/msg/Image",
            ImageSchema::FoxgloveCompressedImage => "foxglove.CompressedImage",
            ImageSchema::FoxgloveRawImage => "foxglove.RawImage",
        }
    }

    /// Whether a schema name is one of the image schemas, without checking anything else (used
    /// to list image topics).
    pub fn is_image_name(name: &str) -> bool {
        matches!(
            name,
            "sensor_msgs/msg/CompressedImage"
                | "sensor_msgs/msg/Image"
                | "sensor_msgs/CompressedImage"
                | "sensor_msgs/Image"
                | "foxglove.CompressedImage"
                | "foxglove.RawImage"
        )
    }

    /// Recognises an image channel from its schema record and message encoding.
    ///
    /// `Ok(None)`: not an image schema (the channel is ignored when listing topics).
    /// `Err`: an image schema in a form larc cannot read, or whose definition is malformed.
    pub fn recognise(
        name: &str,
        encoding: &str,
        data: &[u8],
        message_encoding: &str,
    ) -> Result<Option<ImageSchema>> {
        if !Self::is_image_name(name) {
            return Ok(None);
        }
        let unsupported = || Error::UnsupportedSchema {
            name: name.to_owned(),
            encoding: encoding.to_owned(),
            message_encoding: message_encoding.to_owned(),
            supported: SUPPORTED,
        };
        let malformed = |problem: String| Error::MalformedSchema {
            name: name.to_owned(),
            problem,
        };
        let schema = match name {
            "sensor_msgs/msg/CompressedImage" => ImageSchema::Ros2CompressedImage,
            "sensor_msgs/msg/Image" => ImageSchema::Ros2Image,
            "foxglove.CompressedImage" => ImageSchema::FoxgloveCompressedImage,
            "foxglove.RawImage" => ImageSchema::FoxgloveRawImage,
            // ROS 1 names (ros1msg): a ROS 1 bag converted to MCAP.
            _ => return Err(unsupported()),
        };
        match schema {
            ImageSchema::Ros2CompressedImage | ImageSchema::Ros2Image => {
                if message_encoding != "cdr" {
                    return Err(unsupported());
                }
                match encoding {
                    "ros2msg" => {
                        let text = std::str::from_utf8(data).map_err(|_| {
                            malformed("the ros2msg schema text is not UTF-8".to_owned())
                        })?;
                        let expected = if schema == ImageSchema::Ros2Image {
                            IMAGE_FIELDS
                        } else {
                            COMPRESSED_FIELDS
                        };
                        let found = msg_fields(text);
                        let matches = found.len() == expected.len()
                            && found
                                .iter()
                                .zip(expected)
                                .all(|((ft, fname), (et, ename))| {
                                    fname == ename
                                        && (ft == et
                                            || (*et == "std_msgs/Header" && ft == "Header"))
                                });
                        if !matches {
                            let show = |f: &mut dyn Iterator<Item = String>| {
                                f.collect::<Vec<_>>().join(", ")
                            };
                            return Err(malformed(format!(
                                "its fields are [{}], expected [{}]",
                                show(&mut found.iter().map(|(t, n)| format!("{t} {n}"))),
                                show(&mut expected.iter().map(|(t, n)| format!("{t} {n}")))
                            )));
                        }
                    }
                    // The IDL form carries the same layout; its text is not parsed here.
                    "ros2idl" => {}
                    _ => return Err(unsupported()),
                }
            }
            ImageSchema::FoxgloveCompressedImage | ImageSchema::FoxgloveRawImage => {
                if encoding != "protobuf" || message_encoding != "protobuf" {
                    return Err(unsupported());
                }
                if data.is_empty() {
                    return Err(malformed(
                        "the protobuf schema has no FileDescriptorSet".to_owned(),
                    ));
                }
            }
        }
        Ok(Some(schema))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TEXT: &str = "std_msgs/Header header\nstring format\nuint8[] data\n====\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n";

    #[test]
    fn recognises_and_rejects() {
        assert_eq!(
            ImageSchema::recognise(
                "sensor_msgs/msg/CompressedImage",
                "ros2msg",
                TEXT.as_bytes(),
                "cdr"
            )
            .unwrap(),
            Some(ImageSchema::Ros2CompressedImage)
        );
        assert_eq!(
            ImageSchema::recognise("tf2_msgs/msg/TFMessage", "ros2msg", b"", "cdr").unwrap(),
            None
        );
        let err = ImageSchema::recognise(
            "sensor_msgs/msg/CompressedImage",
            "ros2msg",
            b"string format\nuint8[] data\n",
            "cdr",
        )
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("malformed") && err.contains("expected [std_msgs/Header header"),
            "{err}"
        );
        let err = ImageSchema::recognise(
            "sensor_msgs/CompressedImage",
            "ros1msg",
            TEXT.as_bytes(),
            "ros1",
        )
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("not an image schema larc reads; supported:"),
            "{err}"
        );
        let err =
            ImageSchema::recognise("sensor_msgs/msg/Image", "ros2msg", TEXT.as_bytes(), "json")
                .unwrap_err()
                .to_string();
        assert!(err.contains("messages `json`"), "{err}");
        assert!(ImageSchema::recognise("foxglove.RawImage", "protobuf", b"", "protobuf").is_err());
    }
}
