//! ROS 2 `sensor_msgs/msg/CompressedImage` and `sensor_msgs/msg/Image` in CDR.
//!
//! The CDR reader is written here rather than taken from the `cdr` crate because that crate
//! allocates a sequence's declared length before checking it against the input, so one corrupt
//! length field in a recording could ask for gigabytes. Here every length is checked against the
//! bytes that remain before anything is allocated, and the two message layouts are read field by
//! field in `.msg` order (alignment relative to the end of the 4-byte encapsulation header).

use larc_schemas::pixels::PixelFormat;

use crate::{DecodedImage, Error, Result, compressed_format, compressed_image};

const COMPRESSED: &str = "sensor_msgs/msg/CompressedImage";
const IMAGE: &str = "sensor_msgs/msg/Image";

/// A bounds-checked CDR reader over one message.
struct Cdr<'a> {
    body: &'a [u8],
    pos: usize,
    little: bool,
    schema: &'static str,
}

impl<'a> Cdr<'a> {
    fn new(payload: &'a [u8], schema: &'static str) -> Result<Self> {
        let bad = |problem: String| Error::Message { schema, problem };
        let (header, body) = payload.split_first_chunk::<4>().ok_or_else(|| {
            bad(format!(
                "{} bytes is shorter than the 4-byte CDR encapsulation header",
                payload.len()
            ))
        })?;
        let little = match [header[0], header[1]] {
            [0x00, 0x01] => true,
            [0x00, 0x00] => false,
            [a, b] => {
                return Err(bad(format!(
                    "encapsulation {a:02x}{b:02x} is not plain CDR (0000 big-endian or 0001 little-endian)"
                )));
            }
        };
        Ok(Cdr {
            body,
            pos: 0,
            little,
            schema,
        })
    }

    fn fail(&self, what: &str) -> Error {
        Error::Message {
            schema: self.schema,
            problem: format!(
                "message ends inside `{what}` (at byte {} of {})",
                self.pos + 4,
                self.body.len() + 4
            ),
        }
    }

    fn align(&mut self, n: usize, what: &str) -> Result<()> {
        let pad = (n - self.pos % n) % n;
        if self.pos + pad > self.body.len() {
            return Err(self.fail(what));
        }
        self.pos += pad;
        Ok(())
    }

    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8]> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.body.len())
            .ok_or_else(|| self.fail(what))?;
        let out = &self.body[self.pos..end];
        self.pos = end;
        Ok(out)
    }

    fn u8(&mut self, what: &str) -> Result<u8> {
        Ok(self.take(1, what)?[0])
    }

    fn u32(&mut self, what: &str) -> Result<u32> {
        self.align(4, what)?;
        let b: [u8; 4] = self
            .take(4, what)?
            .try_into()
            .map_err(|_| self.fail(what))?;
        Ok(if self.little {
            u32::from_le_bytes(b)
        } else {
            u32::from_be_bytes(b)
        })
    }

    fn i32(&mut self, what: &str) -> Result<i32> {
        Ok(self.u32(what)? as i32)
    }

    /// A `uint8[]`: length, then bytes, checked against what remains.
    fn bytes(&mut self, what: &str) -> Result<&'a [u8]> {
        let len = self.u32(what)? as usize;
        if len > self.body.len() - self.pos {
            return Err(Error::Message {
                schema: self.schema,
                problem: format!(
                    "`{what}` declares {len} bytes but only {} remain",
                    self.body.len() - self.pos
                ),
            });
        }
        self.take(len, what)
    }

    /// A `string`: length including the terminating NUL, then UTF-8 bytes.
    fn string(&mut self, what: &str) -> Result<String> {
        let raw = self.bytes(what)?;
        let text = raw.strip_suffix(&[0]).unwrap_or(raw);
        String::from_utf8(text.to_vec()).map_err(|_| Error::Message {
            schema: self.schema,
            problem: format!("`{what}` is not UTF-8"),
        })
    }

    /// `std_msgs/Header`: stamp (`builtin_interfaces/Time`) and frame id. Returns the stamp.
    fn header(&mut self) -> Result<Option<i64>> {
        let sec = self.i32("header.stamp.sec")?;
        let nanosec = self.u32("header.stamp.nanosec")?;
        let _frame_id = self.string("header.frame_id")?;
        Ok(stamp_ns(i64::from(sec), nanosec))
    }
}

/// Nanoseconds from a ROS time; an all-zero stamp means "not stamped".
pub(crate) fn stamp_ns(sec: i64, nanosec: u32) -> Option<i64> {
    if sec == 0 && nanosec == 0 {
        return None;
    }
    sec.checked_mul(1_000_000_000)?
        .checked_add(i64::from(nanosec))
}

/// `sensor_msgs/msg/CompressedImage`: header, format, data.
pub(crate) fn compressed(payload: &[u8]) -> Result<DecodedImage> {
    let mut r = Cdr::new(payload, COMPRESSED)?;
    let stamp = r.header()?;
    let format = r.string("format")?;
    let data = r.bytes("data")?;
    let pixel_format = compressed_format(&format, data)?;
    compressed_image(pixel_format, data.to_vec(), stamp)
}

/// The raw encodings larc reads, with their aliases (OpenCV type names that cv_bridge writes).
fn raw_format(encoding: &str) -> Result<PixelFormat> {
    Ok(match encoding {
        "rgb8" => PixelFormat::Rgb8,
        "bgr8" | "8UC3" => PixelFormat::Bgr8,
        "rgba8" => PixelFormat::Rgba8,
        "bgra8" | "8UC4" => PixelFormat::Bgra8,
        "mono8" | "8UC1" => PixelFormat::Mono8,
        "mono16" | "16UC1" => PixelFormat::Mono16,
        other => return Err(Error::UnsupportedEncoding(other.to_owned())),
    })
}

/// The fields of a raw image message, whatever its serialisation.
pub(crate) struct RawFields<'a> {
    pub encoding: &'a str,
    pub width: u32,
    pub height: u32,
    pub step: u32,
    pub big_endian: bool,
    pub data: &'a [u8],
    pub stamp_ns: Option<i64>,
}

/// Packs rows of `step` bytes into rows of `width · bpp` bytes; 16-bit samples become
/// little-endian.
pub(crate) fn pack_raw(schema: &'static str, raw: RawFields<'_>) -> Result<DecodedImage> {
    let RawFields {
        encoding,
        width,
        height,
        step,
        big_endian,
        data,
        stamp_ns,
    } = raw;
    let format = raw_format(encoding)?;
    let bad = |problem: String| Error::Message { schema, problem };
    if width == 0 || height == 0 {
        return Err(Error::Pixels(larc_schemas::SchemaError::Pixels {
            problem: format!("image is {width}×{height}: zero-sized images have no pixels"),
        }));
    }
    let side = larc_schemas::pixels::MAX_SIDE;
    if width > side || height > side {
        return Err(bad(format!(
            "image is {width}×{height}: larger than the {side}-pixel side larc accepts"
        )));
    }
    let bpp = format.bytes_per_pixel().unwrap_or(1);
    let row = width as usize * bpp;
    let step = step as usize;
    if step < row {
        return Err(bad(format!(
            "step {step} is shorter than a row of {width} {encoding} pixels ({row} bytes)"
        )));
    }
    let needed = step * (height as usize - 1) + row;
    if data.len() < needed {
        return Err(bad(format!(
            "{width}×{height} {encoding} with step {step} needs {needed} bytes, found {}",
            data.len()
        )));
    }
    let mut packed = Vec::with_capacity(row * height as usize);
    for y in 0..height as usize {
        packed.extend_from_slice(&data[y * step..y * step + row]);
    }
    if format == PixelFormat::Mono16 && big_endian {
        for pair in packed.chunks_exact_mut(2) {
            pair.swap(0, 1);
        }
    }
    Ok(DecodedImage {
        stamp_ns,
        width,
        height,
        format,
        data: packed,
    })
}

/// `sensor_msgs/msg/Image`: header, height, width, encoding, is_bigendian, step, data.
pub(crate) fn raw(payload: &[u8]) -> Result<DecodedImage> {
    let mut r = Cdr::new(payload, IMAGE)?;
    let stamp = r.header()?;
    let height = r.u32("height")?;
    let width = r.u32("width")?;
    let encoding = r.string("encoding")?;
    let big_endian = r.u8("is_bigendian")? != 0;
    let step = r.u32("step")?;
    let data = r.bytes("data")?;
    pack_raw(
        IMAGE,
        RawFields {
            encoding: &encoding,
            width,
            height,
            step,
            big_endian,
            data,
            stamp_ns: stamp,
        },
    )
}

/// The fields of a `.msg` definition's main message (before the first `===` line), as
/// (type, name) pairs, ignoring comments, blank lines and constants.
pub(crate) fn msg_fields(text: &str) -> Vec<(String, String)> {
    text.lines()
        .take_while(|l| !l.starts_with("==="))
        .filter_map(|line| {
            let line = line.split('#').next().unwrap_or("").trim();
            let mut parts = line.split_whitespace();
            let ty = parts.next()?;
            let name = parts.next()?;
            if name.contains('=') || parts.next().is_some_and(|p| p.starts_with('=')) {
                return None;
            }
            Some((ty.to_owned(), name.to_owned()))
        })
        .collect()
}

/// The expected main-message fields of each ROS 2 image type.
pub(crate) const COMPRESSED_FIELDS: &[(&str, &str)] = &[
    ("std_msgs/Header", "header"),
    ("string", "format"),
    ("uint8[]", "data"),
];
pub(crate) const IMAGE_FIELDS: &[(&str, &str)] = &[
    ("std_msgs/Header", "header"),
    ("uint32", "height"),
    ("uint32", "width"),
    ("string", "encoding"),
    ("uint8", "is_bigendian"),
    ("uint32", "step"),
    ("uint8[]", "data"),
];

#[cfg(test)]
mod tests {
    use super::*;

    fn cdr_string(out: &mut Vec<u8>, s: &str) {
        while !(out.len() - 4).is_multiple_of(4) {
            out.push(0);
        }
        out.extend_from_slice(&((s.len() + 1) as u32).to_le_bytes());
        out.extend_from_slice(s.as_bytes());
        out.push(0);
    }

    fn header(out: &mut Vec<u8>) {
        out.extend_from_slice(&[0, 1, 0, 0]);
        out.extend_from_slice(&5i32.to_le_bytes());
        out.extend_from_slice(&7u32.to_le_bytes());
        cdr_string(out, "camera");
    }

    #[test]
    fn raw_image_with_padding_and_big_endian_mono16() {
        let mut m = Vec::new();
        header(&mut m);
        while !(m.len() - 4).is_multiple_of(4) {
            m.push(0);
        }
        m.extend_from_slice(&2u32.to_le_bytes()); // height
        m.extend_from_slice(&1u32.to_le_bytes()); // width
        cdr_string(&mut m, "mono16");
        m.push(1); // big endian
        while !(m.len() - 4).is_multiple_of(4) {
            m.push(0);
        }
        m.extend_from_slice(&4u32.to_le_bytes()); // step: 2 bytes padding
        m.extend_from_slice(&8u32.to_le_bytes());
        m.extend_from_slice(&[0x12, 0x34, 0xee, 0xee, 0x56, 0x78, 0xee, 0xee]);
        let img = raw(&m).unwrap();
        assert_eq!(img.stamp_ns, Some(5_000_000_007));
        assert_eq!(
            (img.width, img.height, img.format),
            (1, 2, PixelFormat::Mono16)
        );
        assert_eq!(img.data, vec![0x34, 0x12, 0x78, 0x56]);
    }

    #[test]
    fn lying_lengths_are_errors_not_allocations() {
        let mut m = Vec::new();
        header(&mut m);
        cdr_string(&mut m, "jpeg");
        while !(m.len() - 4).is_multiple_of(4) {
            m.push(0);
        }
        m.extend_from_slice(&u32::MAX.to_le_bytes());
        m.extend_from_slice(&[0xff, 0xd8]);
        let err = compressed(&m).unwrap_err().to_string();
        assert!(
            err.contains("declares 4294967295 bytes but only 2 remain"),
            "{err}"
        );
        for cut in [0, 3, 9, 20] {
            assert!(compressed(&m[..cut.min(m.len())]).is_err());
        }
        let err = compressed(&[0x00, 0x02, 0, 0]).unwrap_err().to_string();
        assert!(err.contains("not plain CDR"), "{err}");
    }

    #[test]
    fn unsupported_encodings_are_named() {
        let f = |encoding, width, step, data| RawFields {
            encoding,
            width,
            height: 2,
            step,
            big_endian: false,
            data,
            stamp_ns: None,
        };
        let err = pack_raw(IMAGE, f("yuv422", 2, 4, &[0; 8]))
            .unwrap_err()
            .to_string();
        assert!(err.contains("`yuv422` is not supported"), "{err}");
        let err = pack_raw(IMAGE, f("rgb8", 2, 5, &[0; 8]))
            .unwrap_err()
            .to_string();
        assert!(err.contains("step 5 is shorter"), "{err}");
        let err = pack_raw(IMAGE, f("rgb8", 0, 6, &[]))
            .unwrap_err()
            .to_string();
        assert!(err.contains("zero-sized"), "{err}");
    }

    #[test]
    fn msg_definitions_are_read_like_rosidl() {
        let text = "# a comment\nstd_msgs/Header header # stamp\nstring format\n\nuint8 FOO=1\nuint8[] data\n===\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\n";
        let fields = msg_fields(text);
        let expected: Vec<(String, String)> = COMPRESSED_FIELDS
            .iter()
            .map(|(a, b)| ((*a).into(), (*b).into()))
            .collect();
        assert_eq!(fields, expected);
    }
}
