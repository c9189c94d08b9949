//! From a frame's stored bytes to pixels.
//!
//! A frame keeps its image as it came (see [`crate::frames`]); every stage that needs pixels
//! goes through this module so that JPEG, PNG and the raw ROS encodings are interpreted one
//! way everywhere. JPEG is decoded with `zune-jpeg` (the decoder inside `image`), straight to
//! luma when only grey is wanted, which is both faster and exactly the encoder's Y channel.
//!
//! **Budgets.** A frame may have at most [`MAX_FRAME_PIXELS`] pixels (64 Mi, e.g. 8192 × 8192)
//! and neither side may exceed [`MAX_SIDE`]; both are checked from the header, before any pixel
//! is decoded, the same way for JPEG, PNG and the raw encodings. [`decode_memory`] estimates
//! what decoding a frame takes, so that the stages can reserve it from the process's memory
//! budget ([`crate::budget`]) before they decode.

use image::ImageFormat;
use zune_core::bytestream::ZCursor;
use zune_core::colorspace::ColorSpace;
use zune_core::options::DecoderOptions;
use zune_jpeg::JpegDecoder;

use crate::error::{Result, SchemaError};

/// Largest width or height accepted, so that a corrupt header cannot ask for gigabytes.
pub const MAX_SIDE: u32 = 16_384;

/// Most pixels a frame may have: 64 Mi (8192 × 8192, or a 16384 × 4096 panorama). Robot
/// cameras stay far below it (a 4K frame is 8.3 M, the largest machine-vision sensors about
/// 50 M); decoding a frame of this size takes at most about 770 MB (see [`decode_memory`]), so
/// a frame at the budget still fits the default memory budget with room for the stage's own
/// buffers. A small, highly compressible file can declare 16000 × 16000 (256 M pixels, 3 GB
/// once decoded): it is refused from its header instead.
pub const MAX_FRAME_PIXELS: u64 = 1 << 26;

/// How a frame's `data` is to be read. The names are the `format` column's values (and, for the
/// raw ones, the ROS `sensor_msgs/Image` encodings).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum PixelFormat {
    Jpeg,
    Png,
    Rgb8,
    Bgr8,
    Rgba8,
    Bgra8,
    Mono8,
    /// 16-bit grey, little-endian after decoding.
    Mono16,
}

impl PixelFormat {
    /// Every format name, for error messages.
    pub const NAMES: [&'static str; 8] = [
        "jpeg", "png", "rgb8", "bgr8", "rgba8", "bgra8", "mono8", "mono16",
    ];

    /// The `format` column value.
    pub fn as_str(self) -> &'static str {
        match self {
            PixelFormat::Jpeg => "jpeg",
            PixelFormat::Png => "png",
            PixelFormat::Rgb8 => "rgb8",
            PixelFormat::Bgr8 => "bgr8",
            PixelFormat::Rgba8 => "rgba8",
            PixelFormat::Bgra8 => "bgra8",
            PixelFormat::Mono8 => "mono8",
            PixelFormat::Mono16 => "mono16",
        }
    }

    /// Parses a `format` column value.
    pub fn parse(name: &str) -> Option<PixelFormat> {
        Some(match name {
            "jpeg" => PixelFormat::Jpeg,
            "png" => PixelFormat::Png,
            "rgb8" => PixelFormat::Rgb8,
            "bgr8" => PixelFormat::Bgr8,
            "rgba8" => PixelFormat::Rgba8,
            "bgra8" => PixelFormat::Bgra8,
            "mono8" => PixelFormat::Mono8,
            "mono16" => PixelFormat::Mono16,
            _ => return None,
        })
    }

    /// Bytes per pixel of a raw format, `None` for compressed ones.
    pub fn bytes_per_pixel(self) -> Option<usize> {
        match self {
            PixelFormat::Jpeg | PixelFormat::Png => None,
            PixelFormat::Mono8 => Some(1),
            PixelFormat::Mono16 => Some(2),
            PixelFormat::Rgb8 | PixelFormat::Bgr8 => Some(3),
            PixelFormat::Rgba8 | PixelFormat::Bgra8 => Some(4),
        }
    }

    /// Whether the data is a compressed file (JPEG or PNG).
    pub fn is_compressed(self) -> bool {
        self.bytes_per_pixel().is_none()
    }
}

/// An 8-bit RGB image, rows packed.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    /// `width * height * 3` bytes, R, G, B.
    pub pixels: Vec<u8>,
}

impl RgbImage {
    /// Whether every pixel has R = G = B (a grey frame stored as colour).
    pub fn is_grey(&self) -> bool {
        self.pixels
            .chunks_exact(3)
            .all(|p| p[0] == p[1] && p[1] == p[2])
    }

    /// The luma (ITU-R BT.601, as JPEG's Y) of every pixel; exact for grey pixels.
    pub fn to_gray(&self) -> GrayImage {
        GrayImage {
            width: self.width,
            height: self.height,
            pixels: self
                .pixels
                .chunks_exact(3)
                .map(|p| luma(p[0], p[1], p[2]))
                .collect(),
        }
    }
}

/// An 8-bit grey image, rows packed.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GrayImage {
    pub width: u32,
    pub height: u32,
    /// `width * height` bytes.
    pub pixels: Vec<u8>,
}

/// BT.601 luma in fixed point, rounded; R = G = B = v gives v.
fn luma(r: u8, g: u8, b: u8) -> u8 {
    ((19_595 * u32::from(r) + 38_470 * u32::from(g) + 7_471 * u32::from(b) + 32_768) >> 16) as u8
}

fn err(problem: String) -> SchemaError {
    SchemaError::Pixels { problem }
}

/// Width and height of a compressed image from its header, without decoding the pixels.
pub fn compressed_dimensions(format: PixelFormat, data: &[u8]) -> Result<(u32, u32)> {
    let (w, h) = match format {
        PixelFormat::Jpeg => {
            let mut decoder = JpegDecoder::new(ZCursor::new(data));
            decoder
                .decode_headers()
                .map_err(|e| err(format!("JPEG header does not decode: {e}")))?;
            let info = decoder
                .info()
                .ok_or_else(|| err("JPEG header has no frame".to_owned()))?;
            (u32::from(info.width), u32::from(info.height))
        }
        PixelFormat::Png => {
            let reader =
                image::ImageReader::with_format(std::io::Cursor::new(data), ImageFormat::Png);
            reader
                .into_dimensions()
                .map_err(|e| err(format!("PNG header does not decode: {e}")))?
        }
        raw => return Err(err(format!("{} is not a compressed format", raw.as_str()))),
    };
    check_size(w, h)?;
    Ok((w, h))
}

/// Checks a frame's size against the side and pixel budgets (the same for every format).
pub fn check_size(width: u32, height: u32) -> Result<()> {
    if width == 0 || height == 0 {
        return Err(err(format!(
            "image is {width}×{height}: zero-sized images have no pixels"
        )));
    }
    if width > MAX_SIDE || height > MAX_SIDE {
        return Err(err(format!(
            "image is {width}×{height}: larger than the {MAX_SIDE}-pixel side larc accepts"
        )));
    }
    let pixels = u64::from(width) * u64::from(height);
    if pixels > MAX_FRAME_PIXELS {
        return Err(err(format!(
            "image is {width}×{height} = {pixels} pixels, more than the per-frame budget of {MAX_FRAME_PIXELS} pixels (64 megapixels, e.g. 8192 × 8192) larc decodes; downscale it first"
        )));
    }
    Ok(())
}

/// Width and height of a frame's image without decoding it: from the header of compressed
/// data, from the columns (checked against the data's length) for raw encodings. Both budgets
/// are checked.
pub fn frame_dimensions(
    format: PixelFormat,
    width: u32,
    height: u32,
    data: &[u8],
) -> Result<(u32, u32)> {
    match format.bytes_per_pixel() {
        None => compressed_dimensions(format, data),
        Some(bpp) => {
            check_raw(format, width, height, data, bpp)?;
            Ok((width, height))
        }
    }
}

/// An upper bound of the bytes decoding a `width` × `height` frame of `format` allocates (to
/// grey or to RGB), beyond the frame's own data: JPEG up to 6 bytes per pixel of coefficients
/// (progressive scans are held whole) and 4 of output (RGB, then grey for CMYK); PNG up to 8 of
/// native samples (16-bit RGBA), 3 of RGB and 1 of grey; raw encodings 3 and 1.
pub fn decode_memory(format: PixelFormat, width: u32, height: u32) -> u64 {
    let per_pixel = match format {
        PixelFormat::Jpeg => 10,
        PixelFormat::Png => 12,
        _ => 4,
    };
    u64::from(width) * u64::from(height) * per_pixel
}

fn check_raw(format: PixelFormat, width: u32, height: u32, data: &[u8], bpp: usize) -> Result<()> {
    check_size(width, height)?;
    let expected = width as usize * height as usize * bpp;
    if data.len() != expected {
        return Err(err(format!(
            "{} image {width}×{height} needs {expected} bytes, found {}",
            format.as_str(),
            data.len()
        )));
    }
    Ok(())
}

/// Refuses a JPEG too short for the size it declares. Every 8×8 block of a Huffman-coded JPEG
/// (baseline or progressive, the kinds larc decodes) costs at least one bit, so a complete
/// image has at least a bit per block; the decoder fills what is missing, so a 500-byte file
/// declaring 10529 × 15112 decoded a 159-megapixel image of padding for seconds (found by the
/// `pixels` fuzz target).
fn check_jpeg_payload(width: usize, height: usize, bytes: usize) -> Result<()> {
    let blocks = width.div_ceil(8) * height.div_ceil(8);
    if bytes.saturating_mul(8) < blocks {
        return Err(err(format!(
            "JPEG declares {width}×{height} ({blocks} 8×8 blocks) in {bytes} bytes, less than a bit per block: its image data is truncated"
        )));
    }
    Ok(())
}

/// Checks that a JPEG's data is complete: every scan's entropy-coded data runs into a marker,
/// and the End Of Image marker comes. The decoder fills what is missing with grey and says
/// nothing, so a file cut to half its length decoded "fine" with its lower half grey. Segments
/// are walked by their lengths (an EXIF thumbnail's own End Of Image inside APP1 is skipped
/// with its segment); in entropy-coded data a 0xFF byte is followed by 0x00 (stuffing), a
/// restart marker or the next marker. Bytes after End Of Image are ignored.
fn check_jpeg_complete(data: &[u8]) -> Result<()> {
    let truncated = |at: usize, what: &str| {
        err(format!(
            "JPEG ends at byte {} {what}, before its End Of Image marker: the file is truncated",
            at.min(data.len())
        ))
    };
    let mut i = 2;
    let mut scans = 0usize;
    loop {
        // The next marker: 0xFF (possibly several, as fill) and a marker code.
        while i < data.len() && data[i] != 0xff {
            i += 1;
        }
        while i < data.len() && data[i] == 0xff {
            i += 1;
        }
        let Some(&code) = data.get(i) else {
            return Err(truncated(i, "between segments"));
        };
        let at = i - 1;
        i += 1;
        match code {
            0xd9 => return Ok(()),
            0xd8 | 0xd0..=0xd7 | 0x01 => continue,
            _ => {}
        }
        let len = match (data.get(i), data.get(i + 1)) {
            (Some(&hi), Some(&lo)) => usize::from(u16::from_be_bytes([hi, lo])),
            _ => return Err(truncated(at, "in a segment header")),
        };
        let end = i + len;
        if len < 2 || end > data.len() {
            return Err(truncated(at, &format!("in a segment of {len} bytes")));
        }
        i = end;
        if code == 0xda {
            scans += 1;
            // Entropy-coded data up to the next marker.
            loop {
                while i < data.len() && data[i] != 0xff {
                    i += 1;
                }
                match data.get(i + 1) {
                    None => {
                        return Err(truncated(i, &format!("in the image data of scan {scans}")));
                    }
                    Some(0x00 | 0xd0..=0xd7) => i += 2,
                    Some(0xff) => i += 1,
                    Some(_) => break,
                }
            }
        }
    }
}

fn decode_jpeg(data: &[u8], colorspace: ColorSpace) -> Result<(u32, u32, Vec<u8>)> {
    let options = DecoderOptions::default()
        .set_max_width(MAX_SIDE as usize)
        .set_max_height(MAX_SIDE as usize)
        .jpeg_set_out_colorspace(colorspace);
    let mut decoder = JpegDecoder::new_with_options(ZCursor::new(data), options);
    decoder
        .decode_headers()
        .map_err(|e| err(format!("JPEG header does not decode: {e}")))?;
    if let Some((w, h)) = decoder.dimensions() {
        check_size(
            u32::try_from(w).unwrap_or(u32::MAX),
            u32::try_from(h).unwrap_or(u32::MAX),
        )?;
        check_jpeg_payload(w, h, data.len())?;
    }
    check_jpeg_complete(data)?;
    // CMYK and YCCK JPEGs (Adobe's print files) decode to RGB only; grey is taken from that.
    if colorspace == ColorSpace::Luma
        && matches!(
            decoder.input_colorspace(),
            Some(ColorSpace::CMYK | ColorSpace::YCCK)
        )
    {
        let (w, h, rgb) = decode_jpeg(data, ColorSpace::RGB)?;
        let grey = RgbImage {
            width: w,
            height: h,
            pixels: rgb,
        }
        .to_gray();
        return Ok((w, h, grey.pixels));
    }
    // zune-jpeg panics on some malformed scans (an `unwrap` in its AVX2 IDCT, found by the
    // `pixels` fuzz target); a frame from someone else's recording must not abort larc.
    let pixels = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| decoder.decode()))
        .map_err(|_| {
            err("JPEG decoder failed on this image (it panicked): the JPEG is malformed".to_owned())
        })?
        .map_err(|e| err(format!("JPEG does not decode: {e}")))?;
    let info = decoder
        .info()
        .ok_or_else(|| err("JPEG has no frame header".to_owned()))?;
    let (w, h) = (u32::from(info.width), u32::from(info.height));
    check_size(w, h)?;
    let channels = if colorspace == ColorSpace::Luma { 1 } else { 3 };
    if pixels.len() != w as usize * h as usize * channels {
        return Err(err(format!(
            "JPEG decoded to {} bytes for {w}×{h}",
            pixels.len()
        )));
    }
    Ok((w, h, pixels))
}

fn decode_png(data: &[u8]) -> Result<image::DynamicImage> {
    compressed_dimensions(PixelFormat::Png, data)?;
    // The decoder's own allocation limit (512 MiB by default) would refuse some images inside
    // larc's budgets and not others of the same size (it counts native samples): larc's pixel
    // budget decides, the same way as for JPEG, and the limit only backs it up.
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(MAX_SIDE);
    limits.max_image_height = Some(MAX_SIDE);
    limits.max_alloc = Some(MAX_FRAME_PIXELS * 8 + (64 << 20));
    let mut reader = image::ImageReader::with_format(std::io::Cursor::new(data), ImageFormat::Png);
    reader.limits(limits);
    reader
        .decode()
        .map_err(|e| err(format!("PNG does not decode: {e}")))
}

/// Decodes a frame's data to RGB. `width` and `height` are the frame's columns; for compressed
/// data the header's size wins and must be non-zero.
pub fn decode_rgb(format: PixelFormat, width: u32, height: u32, data: &[u8]) -> Result<RgbImage> {
    let (width, height, pixels) = match format {
        PixelFormat::Jpeg => decode_jpeg(data, ColorSpace::RGB)?,
        PixelFormat::Png => {
            let img = decode_png(data)?.into_rgb8();
            (img.width(), img.height(), img.into_raw())
        }
        PixelFormat::Rgb8 => {
            check_raw(format, width, height, data, 3)?;
            (width, height, data.to_vec())
        }
        PixelFormat::Bgr8 => {
            check_raw(format, width, height, data, 3)?;
            (
                width,
                height,
                data.chunks_exact(3)
                    .flat_map(|p| [p[2], p[1], p[0]])
                    .collect(),
            )
        }
        PixelFormat::Rgba8 => {
            check_raw(format, width, height, data, 4)?;
            (
                width,
                height,
                data.chunks_exact(4)
                    .flat_map(|p| [p[0], p[1], p[2]])
                    .collect(),
            )
        }
        PixelFormat::Bgra8 => {
            check_raw(format, width, height, data, 4)?;
            (
                width,
                height,
                data.chunks_exact(4)
                    .flat_map(|p| [p[2], p[1], p[0]])
                    .collect(),
            )
        }
        PixelFormat::Mono8 | PixelFormat::Mono16 => {
            let g = decode_gray(format, width, height, data)?;
            (
                g.width,
                g.height,
                g.pixels.iter().flat_map(|&v| [v, v, v]).collect(),
            )
        }
    };
    Ok(RgbImage {
        width,
        height,
        pixels,
    })
}

/// Decodes a frame's data to grey (luma). 16-bit grey keeps its high byte.
pub fn decode_gray(format: PixelFormat, width: u32, height: u32, data: &[u8]) -> Result<GrayImage> {
    let (width, height, pixels) = match format {
        PixelFormat::Jpeg => decode_jpeg(data, ColorSpace::Luma)?,
        PixelFormat::Png => {
            let img = decode_png(data)?;
            if img.color().has_color() {
                let rgb = img.into_rgb8();
                let (w, h) = (rgb.width(), rgb.height());
                return Ok(RgbImage {
                    width: w,
                    height: h,
                    pixels: rgb.into_raw(),
                }
                .to_gray());
            }
            let g = img.into_luma8();
            (g.width(), g.height(), g.into_raw())
        }
        PixelFormat::Mono8 => {
            check_raw(format, width, height, data, 1)?;
            (width, height, data.to_vec())
        }
        PixelFormat::Mono16 => {
            check_raw(format, width, height, data, 2)?;
            (width, height, data.chunks_exact(2).map(|p| p[1]).collect())
        }
        PixelFormat::Rgb8 | PixelFormat::Bgr8 | PixelFormat::Rgba8 | PixelFormat::Bgra8 => {
            return Ok(decode_rgb(format, width, height, data)?.to_gray());
        }
    };
    Ok(GrayImage {
        width,
        height,
        pixels,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn encode(img: &image::RgbImage, format: ImageFormat) -> Vec<u8> {
        let mut out = std::io::Cursor::new(Vec::new());
        img.write_to(&mut out, format).unwrap();
        out.into_inner()
    }

    #[test]
    fn raw_encodings_agree() {
        let rgb = vec![10u8, 20, 30, 200, 100, 0];
        let bgr = vec![30u8, 20, 10, 0, 100, 200];
        let rgba = vec![10u8, 20, 30, 255, 200, 100, 0, 255];
        let a = decode_rgb(PixelFormat::Rgb8, 2, 1, &rgb).unwrap();
        assert_eq!(a, decode_rgb(PixelFormat::Bgr8, 2, 1, &bgr).unwrap());
        assert_eq!(a, decode_rgb(PixelFormat::Rgba8, 2, 1, &rgba).unwrap());
        let mono16 = vec![0x34u8, 0x12, 0xff, 0xee];
        assert_eq!(
            decode_gray(PixelFormat::Mono16, 2, 1, &mono16)
                .unwrap()
                .pixels,
            vec![0x12, 0xee]
        );
    }

    #[test]
    fn wrong_sizes_are_errors() {
        assert!(
            decode_rgb(PixelFormat::Rgb8, 2, 2, &[0; 11])
                .unwrap_err()
                .to_string()
                .contains("needs 12 bytes, found 11")
        );
        assert!(
            decode_gray(PixelFormat::Mono8, 0, 5, &[])
                .unwrap_err()
                .to_string()
                .contains("zero-sized")
        );
        assert!(
            decode_rgb(PixelFormat::Jpeg, 0, 0, b"not a jpeg")
                .unwrap_err()
                .to_string()
                .contains("JPEG")
        );
    }

    /// The smallest JPEG an encoder makes for its size (one colour, every block alike) passes
    /// the bit-per-block bound with room; cut short, it is refused as truncated.
    #[test]
    fn uniform_jpegs_decode_and_truncated_ones_are_refused() {
        for (w, h) in [(640u32, 480u32), (2048, 2048), (9, 3)] {
            let img = image::GrayImage::from_pixel(w, h, image::Luma([0]));
            let mut out = std::io::Cursor::new(Vec::new());
            img.write_to(&mut out, ImageFormat::Jpeg).unwrap();
            let jpeg = out.into_inner();
            let blocks = (w.div_ceil(8) * h.div_ceil(8)) as usize;
            assert!(
                jpeg.len() * 8 >= 2 * blocks,
                "{w}×{h}: {} bytes",
                jpeg.len()
            );
            let back = decode_gray(PixelFormat::Jpeg, 0, 0, &jpeg).unwrap();
            assert_eq!((back.width, back.height), (w, h));
            if blocks > 8 * 400 {
                let cut = &jpeg[..400];
                let e = decode_gray(PixelFormat::Jpeg, 0, 0, cut).unwrap_err();
                assert!(e.to_string().contains("truncated"), "{e}");
            }
        }
    }

    #[test]
    fn grey_luma_is_exact_and_jpeg_png_decode() {
        assert_eq!(luma(77, 77, 77), 77);
        assert_eq!(luma(255, 255, 255), 255);
        let img = image::RgbImage::from_fn(16, 8, |x, y| {
            image::Rgb([(x * 16) as u8, (y * 32) as u8, 128])
        });
        let png = encode(&img, ImageFormat::Png);
        let back = decode_rgb(PixelFormat::Png, 0, 0, &png).unwrap();
        assert_eq!(back.pixels, img.as_raw().clone());
        assert_eq!(
            compressed_dimensions(PixelFormat::Png, &png).unwrap(),
            (16, 8)
        );
        let jpeg = encode(&img, ImageFormat::Jpeg);
        assert_eq!(
            compressed_dimensions(PixelFormat::Jpeg, &jpeg).unwrap(),
            (16, 8)
        );
        let g = decode_gray(PixelFormat::Jpeg, 0, 0, &jpeg).unwrap();
        assert_eq!((g.width, g.height, g.pixels.len()), (16, 8, 128));
        assert!(
            !decode_rgb(PixelFormat::Jpeg, 0, 0, &jpeg)
                .unwrap()
                .is_grey()
        );
    }

    /// A JPEG cut anywhere after its headers (in or between its scans) is refused as truncated;
    /// whole, or with bytes after its End Of Image marker, it decodes.
    #[test]
    fn jpegs_cut_anywhere_in_their_data_are_truncated() {
        let img = image::RgbImage::from_fn(64, 48, |x, y| {
            image::Rgb([(x * 4) as u8, (y * 5) as u8, ((x * y) % 256) as u8])
        });
        let jpeg = encode(&img, ImageFormat::Jpeg);
        let sos = jpeg.windows(2).position(|w| w == [0xff, 0xda]).unwrap();
        let data = sos + 2 + usize::from(u16::from_be_bytes([jpeg[sos + 2], jpeg[sos + 3]]));
        for cut in (data..jpeg.len() - 1).step_by(7).chain([jpeg.len() - 1]) {
            let e = decode_gray(PixelFormat::Jpeg, 0, 0, &jpeg[..cut]).unwrap_err();
            assert!(e.to_string().contains("truncated"), "cut at {cut}: {e}");
        }
        decode_gray(PixelFormat::Jpeg, 0, 0, &jpeg).unwrap();
        let mut trailing = jpeg.clone();
        trailing.extend_from_slice(b"\0\0camera trailer");
        decode_rgb(PixelFormat::Jpeg, 0, 0, &trailing).unwrap();
    }

    /// The same size of JPEG and PNG is refused the same way, from the header.
    #[test]
    fn the_pixel_budget_is_the_same_for_every_format() {
        let big = image::GrayImage::new(9000, 8000);
        let mut errors = Vec::new();
        for format in [ImageFormat::Jpeg, ImageFormat::Png] {
            let mut out = std::io::Cursor::new(Vec::new());
            big.write_to(&mut out, format).unwrap();
            let f = if format == ImageFormat::Png {
                PixelFormat::Png
            } else {
                PixelFormat::Jpeg
            };
            let bytes = out.into_inner();
            let e = compressed_dimensions(f, &bytes).unwrap_err().to_string();
            assert_eq!(e, decode_gray(f, 0, 0, &bytes).unwrap_err().to_string());
            errors.push(e);
        }
        errors.push(
            decode_gray(PixelFormat::Mono8, 9000, 8000, &vec![0; 72_000_000])
                .unwrap_err()
                .to_string(),
        );
        assert!(errors.iter().all(|e| e == &errors[0]), "{errors:?}");
        assert!(errors[0].contains("per-frame budget"), "{}", errors[0]);
        assert!(check_size(8192, 8192).is_ok());
    }
}
