//! `foxglove.CompressedImage` and `foxglove.RawImage` in protobuf, with the message types of
//! the `foxglove` crate (decoded by `prost`, which checks every length against the input).

use foxglove::schemas::{CompressedImage, RawImage, Timestamp};
use prost::Message;

use crate::ros2::{RawFields, pack_raw};
use crate::{DecodedImage, Error, Result, compressed_format, compressed_image};

fn stamp(t: Option<&Timestamp>) -> Option<i64> {
    t.and_then(|t| crate::ros2::stamp_ns(i64::from(t.sec()), t.nsec()))
}

/// `foxglove.CompressedImage`: timestamp, frame_id, data, format.
pub(crate) fn compressed(payload: &[u8]) -> Result<DecodedImage> {
    let m = <CompressedImage as Message>::decode(payload).map_err(|e| Error::Message {
        schema: "foxglove.CompressedImage",
        problem: e.to_string(),
    })?;
    let format = compressed_format(&m.format, &m.data)?;
    compressed_image(format, m.data.to_vec(), stamp(m.timestamp.as_ref()))
}

/// `foxglove.RawImage`: timestamp, frame_id, width, height, encoding, step, data.
pub(crate) fn raw(payload: &[u8]) -> Result<DecodedImage> {
    let m = <RawImage as Message>::decode(payload).map_err(|e| Error::Message {
        schema: "foxglove.RawImage",
        problem: e.to_string(),
    })?;
    // foxglove's 16-bit encodings are little-endian by definition.
    pack_raw(
        "foxglove.RawImage",
        RawFields {
            encoding: &m.encoding,
            width: m.width,
            height: m.height,
            step: m.step,
            big_endian: false,
            data: &m.data,
            stamp_ns: stamp(m.timestamp.as_ref()),
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use larc_schemas::pixels::PixelFormat;

    #[test]
    fn raw_image_round_trip_through_prost() {
        let m = RawImage {
            timestamp: Some(Timestamp::new(3, 4)),
            frame_id: "cam".into(),
            width: 2,
            height: 1,
            encoding: "bgr8".into(),
            step: 6,
            data: vec![1, 2, 3, 4, 5, 6].into(),
        };
        let img = raw(&m.encode_to_vec()).unwrap();
        assert_eq!(img.stamp_ns, Some(3_000_000_004));
        assert_eq!(
            (img.width, img.height, img.format),
            (2, 1, PixelFormat::Bgr8)
        );
        assert_eq!(img.data, vec![1, 2, 3, 4, 5, 6]);
        let err = compressed(&[0x0a, 0xff, 0xff, 0xff, 0x0f])
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("foxglove.CompressedImage message does not parse"),
            "{err}"
        );
    }
}
