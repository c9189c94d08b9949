//! The decode stage: image messages and image files into `frames` rows.
//!
//! Robots record camera images as ROS 2 messages in MCAP files (`ros2 bag record`), as
//! foxglove protobuf messages, or as folders of JPEG/PNG files. This crate understands the
//! *contents* of those records; reading the files themselves (MCAP chunks, directories) is the
//! pipeline's job, which hands each message's bytes here.
//!
//! - [`ImageSchema::recognise`] decides from an MCAP channel's schema (name, encoding, text) and
//!   message encoding whether, and how, its messages hold images, with an error that lists what
//!   was found and what is supported.
//! - [`decode_message`] parses one message (CDR for ROS 2, protobuf for foxglove) into a
//!   [`DecodedImage`]: compressed images keep their original bytes, raw images are packed
//!   (row padding removed, 16-bit samples little-endian).
//! - [`decode_file`] does the same for the bytes of an image file.
//! - [`verify`] checks that the pixels really decode (a JPEG that does not decode is bad input).
//! - [`frame_to_cdr`] and [`compressed_image_cdr`] go the other way: a frame as the ROS 2
//!   message a camera would have sent (for recordings and replays).
//! - [`natural_cmp`] orders image files as people number them (`2.jpg` before `10.jpg`).

mod encode;
mod foxglove;
mod ros2;
mod schema;

use std::cmp::Ordering;

use larc_schemas::frames::Frame;
use larc_schemas::pixels::{self, PixelFormat};
use serde::{Deserialize, Serialize};

pub use encode::{COMPRESSED_IMAGE_TEXT, IMAGE_TEXT, compressed_image_cdr, frame_to_cdr};
pub use schema::ImageSchema;

/// `Result` with the decode [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What can be wrong with a message or an image file. The pipeline adds the file, topic and
/// message index.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The channel's schema is not an image schema larc reads.
    #[error(
        "schema `{name}` (encoding `{encoding}`, messages `{message_encoding}`) is not an image schema larc reads; supported: {supported}"
    )]
    UnsupportedSchema {
        name: String,
        encoding: String,
        message_encoding: String,
        supported: &'static str,
    },
    /// The schema claims to be an image schema but its definition does not match.
    #[error("schema `{name}` is malformed: {problem}")]
    MalformedSchema { name: String, problem: String },
    /// The message bytes do not parse as the schema says.
    #[error("{schema} message does not parse: {problem}")]
    Message {
        schema: &'static str,
        problem: String,
    },
    /// A raw image encoding larc cannot read.
    #[error(
        "image encoding `{0}` is not supported; supported: rgb8, bgr8, rgba8, bgra8, mono8, mono16 (also 8UC1, 8UC3, 8UC4, 16UC1)"
    )]
    UnsupportedEncoding(String),
    /// A compressed format larc cannot read.
    #[error("compressed image format `{0}` is not supported; supported: jpeg, png")]
    UnsupportedFormat(String),
    /// The pixels do not decode, or the image has no pixels.
    #[error(transparent)]
    Pixels(#[from] larc_schemas::SchemaError),
    /// A parameter that cannot work.
    #[error("{0}")]
    Params(String),
    /// A file that is not a JPEG or PNG image.
    #[error("not a JPEG or PNG image (first bytes {0})")]
    NotAnImage(String),
}

/// How thoroughly images are checked while decoding.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Verify {
    /// Decode every image fully: a frame that reaches the table is known to decode.
    #[default]
    Full,
    /// Read only the header (size) of compressed images: faster, but a corrupt image body is
    /// found only by the stage that decodes it.
    Header,
}

/// Parameters of the decode stage.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Params {
    /// How images are checked.
    pub verify: Verify,
    /// Frame rate assumed for image folders, which carry no time: frame i gets
    /// `timestamp_ns = i · 1e9 / fps`.
    pub folder_fps: f64,
}

impl Default for Params {
    fn default() -> Self {
        Params {
            verify: Verify::Full,
            folder_fps: 1.0,
        }
    }
}

impl Params {
    /// Rejects parameters that cannot work.
    pub fn validate(&self) -> Result<()> {
        if !(self.folder_fps.is_finite() && self.folder_fps > 0.0) {
            return Err(Error::Params(format!(
                "decode.folder_fps must be a positive number of frames per second, found {}",
                self.folder_fps
            )));
        }
        // Frames are stamped in whole nanoseconds: more than 1e9 per second would give two
        // frames the same time (the range of timestamps is checked against the folder's size).
        if self.folder_fps > 1e9 {
            return Err(Error::Params(format!(
                "decode.folder_fps {} is more than 1e9 frames per second: frames would share their nanosecond timestamps",
                self.folder_fps
            )));
        }
        Ok(())
    }
}

/// An image as it came out of a message or file, before it is placed in a traversal.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DecodedImage {
    /// The message's own stamp (header or protobuf timestamp), if it has a non-zero one.
    pub stamp_ns: Option<i64>,
    pub width: u32,
    pub height: u32,
    pub format: PixelFormat,
    /// Original compressed bytes, or packed raw pixels.
    pub data: Vec<u8>,
}

impl DecodedImage {
    /// Places the image in a traversal as a `frames` row.
    pub fn into_frame(self, place: FramePlace) -> Frame {
        Frame {
            traversal: place.traversal,
            frame_index: place.frame_index,
            timestamp_ns: self.stamp_ns.unwrap_or(place.fallback_time_ns),
            source: place.source,
            topic: place.topic,
            message_index: place.message_index,
            width: self.width,
            height: self.height,
            format: self.format,
            data: self.data,
        }
    }
}

/// Where a decoded image goes: the row fields that come from the container, not the message.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FramePlace {
    pub traversal: String,
    pub frame_index: u32,
    /// Log time (MCAP) or nominal time (folders), used when the message has no stamp.
    pub fallback_time_ns: i64,
    pub source: String,
    pub topic: Option<String>,
    pub message_index: u64,
}

/// Parses one message of a recognised image schema.
pub fn decode_message(schema: ImageSchema, payload: &[u8]) -> Result<DecodedImage> {
    match schema {
        ImageSchema::Ros2CompressedImage => ros2::compressed(payload),
        ImageSchema::Ros2Image => ros2::raw(payload),
        ImageSchema::FoxgloveCompressedImage => foxglove::compressed(payload),
        ImageSchema::FoxgloveRawImage => foxglove::raw(payload),
    }
}

/// Reads the bytes of an image file (JPEG or PNG, recognised by content, not by name).
pub fn decode_file(bytes: &[u8]) -> Result<DecodedImage> {
    let format = sniff(bytes).ok_or_else(|| {
        Error::NotAnImage(
            bytes
                .iter()
                .take(8)
                .map(|b| format!("{b:02x}"))
                .collect::<Vec<_>>()
                .join(" "),
        )
    })?;
    compressed_image(format, bytes.to_vec(), None)
}

/// JPEG or PNG from the magic bytes.
pub fn sniff(bytes: &[u8]) -> Option<PixelFormat> {
    if bytes.starts_with(&[0xff, 0xd8, 0xff]) {
        Some(PixelFormat::Jpeg)
    } else if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        Some(PixelFormat::Png)
    } else {
        None
    }
}

/// A compressed image: its size comes from its own header.
fn compressed_image(
    format: PixelFormat,
    data: Vec<u8>,
    stamp_ns: Option<i64>,
) -> Result<DecodedImage> {
    let (width, height) = pixels::compressed_dimensions(format, &data)?;
    Ok(DecodedImage {
        stamp_ns,
        width,
        height,
        format,
        data,
    })
}

/// The pixel format named by a `CompressedImage.format` string. ROS's image_transport writes
/// strings such as `jpeg`, `png`, `bgr8; jpeg compressed bgr8` or `rgb8; png compressed`; the
/// data's magic bytes decide when the string is vague.
fn compressed_format(format: &str, data: &[u8]) -> Result<PixelFormat> {
    let lower = format.to_ascii_lowercase();
    let named = if lower.contains("jpeg") || lower.contains("jpg") {
        Some(PixelFormat::Jpeg)
    } else if lower.contains("png") {
        Some(PixelFormat::Png)
    } else {
        None
    };
    match (named, sniff(data)) {
        (_, Some(found)) => Ok(found),
        (Some(named), None) => Ok(named),
        (None, None) => Err(Error::UnsupportedFormat(format.to_owned())),
    }
}

/// Checks that the image's pixels decode.
pub fn verify(image: &DecodedImage, level: Verify) -> Result<()> {
    match (level, image.format.is_compressed()) {
        (Verify::Header, true) => Ok(()),
        _ => {
            // Decoding takes memory with the image's size: reserved from the process's budget
            // first, so that a batch decoded on many threads stays within it.
            let _share = larc_schemas::budget::reserve(
                pixels::decode_memory(image.format, image.width, image.height),
                || {
                    format!(
                        "verifying a {}×{} {} image",
                        image.width,
                        image.height,
                        image.format.as_str()
                    )
                },
            )?;
            let decoded =
                pixels::decode_gray(image.format, image.width, image.height, &image.data)?;
            if (decoded.width, decoded.height) != (image.width, image.height) {
                return Err(Error::Pixels(larc_schemas::SchemaError::Pixels {
                    problem: format!(
                        "header says {}×{} but the image decodes to {}×{}",
                        image.width, image.height, decoded.width, decoded.height
                    ),
                }));
            }
            Ok(())
        }
    }
}

/// Natural order of file names: digit runs compare by their value, so `Image2` < `Image10`
/// and `9.jpg` < `010.jpg`; otherwise byte order ([`larc_schemas::frames::natural_cmp`]).
pub fn natural_cmp(a: &str, b: &str) -> Ordering {
    larc_schemas::frames::natural_cmp(a, b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn natural_order_puts_2_before_10() {
        let mut names = vec!["10.jpg", "2.jpg", "1.jpg", "Image010.jpg", "Image002.jpg"];
        names.sort_by(|a, b| natural_cmp(a, b));
        assert_eq!(
            names,
            vec!["1.jpg", "2.jpg", "10.jpg", "Image002.jpg", "Image010.jpg"]
        );
    }

    #[test]
    fn files_are_recognised_by_content() {
        assert!(
            matches!(decode_file(b"GIF89a...."), Err(Error::NotAnImage(s)) if s.starts_with("47 49 46"))
        );
        let img = image::RgbImage::from_pixel(4, 3, image::Rgb([1, 2, 3]));
        let mut png = std::io::Cursor::new(Vec::new());
        img.write_to(&mut png, image::ImageFormat::Png).unwrap();
        let d = decode_file(png.get_ref()).unwrap();
        assert_eq!((d.width, d.height, d.format), (4, 3, PixelFormat::Png));
        verify(&d, Verify::Full).unwrap();
    }

    #[test]
    fn compressed_format_strings_of_image_transport() {
        let jpeg = [0xffu8, 0xd8, 0xff, 0xe0];
        assert_eq!(
            compressed_format("bgr8; jpeg compressed bgr8", &jpeg).unwrap(),
            PixelFormat::Jpeg
        );
        assert_eq!(
            compressed_format("png", b"\x89PNG\r\n\x1a\n").unwrap(),
            PixelFormat::Png
        );
        assert_eq!(compressed_format("jpeg", b"xx").unwrap(), PixelFormat::Jpeg);
        assert!(compressed_format("webp", b"RIFF").is_err());
    }

    #[test]
    fn params_validate() {
        assert!(Params::default().validate().is_ok());
        let bad = Params {
            folder_fps: 0.0,
            ..Params::default()
        };
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("folder_fps")
        );
    }
}
