//! The other direction: frames as the ROS 2 messages a camera would have sent, CDR little
//! endian, with the `.msg` definitions as rosbag2 stores them. Pure: bytes in, bytes out (the
//! callers write the files or publish the messages).

use larc_schemas::frames::Frame;
use serde::Serialize;

use crate::ImageSchema;

/// `sensor_msgs/msg/CompressedImage` as rosbag2 stores its definition.
pub const COMPRESSED_IMAGE_TEXT: &str = "std_msgs/Header header\nstring format\nuint8[] data\n\
================================================================================\n\
MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n\
================================================================================\n\
MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n";

/// `sensor_msgs/msg/Image` as rosbag2 stores its definition.
pub const IMAGE_TEXT: &str = "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n\
uint8 is_bigendian\nuint32 step\nuint8[] data\n\
================================================================================\n\
MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n\
================================================================================\n\
MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n";

#[derive(Serialize)]
struct Time {
    sec: i32,
    nanosec: u32,
}

#[derive(Serialize)]
struct Header<'a> {
    stamp: Time,
    frame_id: &'a str,
}

/// `sensor_msgs/msg/CompressedImage`, fields in .msg order.
#[derive(Serialize)]
struct CompressedImage<'a> {
    header: Header<'a>,
    format: &'a str,
    #[serde(with = "serde_bytes")]
    data: &'a [u8],
}

/// `sensor_msgs/msg/Image`, fields in .msg order.
#[derive(Serialize)]
struct Image<'a> {
    header: Header<'a>,
    height: u32,
    width: u32,
    encoding: &'a str,
    is_bigendian: u8,
    step: u32,
    #[serde(with = "serde_bytes")]
    data: &'a [u8],
}

fn header(stamp_ns: i64, frame_id: &str) -> Header<'_> {
    Header {
        stamp: Time {
            sec: stamp_ns.div_euclid(1_000_000_000) as i32,
            nanosec: stamp_ns.rem_euclid(1_000_000_000) as u32,
        },
        frame_id,
    }
}

/// One compressed image (`format` `jpeg` or `png`, the file's bytes) as a CDR
/// `sensor_msgs/msg/CompressedImage` stamped `stamp_ns`.
pub fn compressed_image_cdr(
    stamp_ns: i64,
    frame_id: &str,
    format: &str,
    data: &[u8],
) -> Result<Vec<u8>, cdr::Error> {
    let msg = CompressedImage {
        header: header(stamp_ns, frame_id),
        format,
        data,
    };
    cdr::serialize::<_, _, cdr::CdrLe>(&msg, cdr::Infinite)
}

/// A larc frame as the ROS 2 message a camera would have sent: `CompressedImage` for JPEG and
/// PNG frames (the bytes as they are), `Image` for raw frames (rows packed, little endian).
pub fn frame_to_cdr(frame: &Frame, frame_id: &str) -> Result<(ImageSchema, Vec<u8>), cdr::Error> {
    let Some(bytes_per_pixel) = frame.format.bytes_per_pixel() else {
        let bytes = compressed_image_cdr(
            frame.timestamp_ns,
            frame_id,
            frame.format.as_str(),
            &frame.data,
        )?;
        return Ok((ImageSchema::Ros2CompressedImage, bytes));
    };
    let msg = Image {
        header: header(frame.timestamp_ns, frame_id),
        height: frame.height,
        width: frame.width,
        encoding: frame.format.as_str(),
        is_bigendian: 0,
        step: frame.width * bytes_per_pixel as u32,
        data: &frame.data,
    };
    Ok((
        ImageSchema::Ros2Image,
        cdr::serialize::<_, _, cdr::CdrLe>(&msg, cdr::Infinite)?,
    ))
}
