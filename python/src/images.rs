//! Images from Python into the kernels' frames: numpy `uint8` arrays (H×W grey, H×W×3 RGB,
//! H×W×1 grey; stacks of them N×H×W×C) and encoded JPEG or PNG bytes, decoded as larc decodes
//! recorded frames.
//!
//! Arrays are read in place (a C-contiguous array is borrowed, not copied; any other is made
//! contiguous once) while the interpreter is released. The kernels take frames that own their
//! bytes ([`Frame::data`]), so each frame is copied once into the kernel's frame, a batch of
//! [`FRAME_BATCH`] frames at a time, which bounds the memory of a long list: the same batches,
//! in the same order, as the stage reads from a frames table.

use larc_kernels::batches::FRAME_BATCH;
use larc_schemas::frames::Frame;
use larc_schemas::pixels::{self, PixelFormat};
use numpy::{
    PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyList, PyTuple};
use rayon::prelude::*;

use crate::error::larc_error;

/// What images are accepted, for errors.
pub const ACCEPTED: &str = "numpy uint8 arrays of H×W (grey), H×W×3 (RGB) or H×W×1 (grey), \
     a stack of them (N×H×W×3, N×H×W×1), a list of them, or encoded JPEG/PNG bytes";

/// The Python objects the images are read from, held (and borrowed) for the call.
pub struct Held<'py> {
    items: Vec<HeldItem<'py>>,
}

enum HeldItem<'py> {
    /// An array of `count` images of `height` × `width` × `channels` (1 or 3), rows packed.
    Array {
        array: PyReadonlyArrayDyn<'py, u8>,
        count: usize,
        height: usize,
        width: usize,
        channels: usize,
    },
    Encoded(Bound<'py, PyBytes>),
}

/// One image, borrowed from the Python object that holds it.
#[derive(Clone, Copy)]
pub enum Pixels<'a> {
    Raw {
        format: PixelFormat,
        width: u32,
        height: u32,
        data: &'a [u8],
    },
    Encoded(&'a [u8]),
}

impl<'py> Held<'py> {
    /// Reads `obj`: one image, a stack, or a list or tuple of images. `what` names the
    /// argument in errors.
    pub fn read(obj: &Bound<'py, PyAny>, what: &str) -> PyResult<Held<'py>> {
        let mut items = Vec::new();
        if obj.is_instance_of::<PyList>() || obj.is_instance_of::<PyTuple>() {
            for (i, item) in obj.try_iter()?.enumerate() {
                let item = item?;
                let at = format!("{what}[{i}]");
                match HeldItem::read(&item, &at)? {
                    HeldItem::Array { count, .. } if count != 1 => {
                        return Err(PyValueError::new_err(format!(
                            "{at} is a stack of {count} images; a list holds one image per item (H×W, H×W×3 or H×W×1)"
                        )));
                    }
                    held => items.push(held),
                }
            }
        } else {
            items.push(HeldItem::read(obj, what)?);
        }
        Ok(Held { items })
    }

    /// Every image, borrowed, in order.
    pub fn pixels(&self) -> PyResult<Vec<Pixels<'_>>> {
        let mut out = Vec::new();
        for item in &self.items {
            match item {
                HeldItem::Array {
                    array,
                    count,
                    height,
                    width,
                    channels,
                } => {
                    let data = array.as_slice().map_err(|e| {
                        PyValueError::new_err(format!("an image array cannot be read: {e}"))
                    })?;
                    let per = height * width * channels;
                    let format = if *channels == 3 {
                        PixelFormat::Rgb8
                    } else {
                        PixelFormat::Mono8
                    };
                    for i in 0..*count {
                        let Some(image) = data.get(i * per..(i + 1) * per) else {
                            return Err(PyValueError::new_err(
                                "an image array is shorter than its shape",
                            ));
                        };
                        out.push(Pixels::Raw {
                            format,
                            width: side(*width)?,
                            height: side(*height)?,
                            data: image,
                        });
                    }
                }
                HeldItem::Encoded(bytes) => out.push(Pixels::Encoded(bytes.as_bytes())),
            }
        }
        Ok(out)
    }
}

/// A shape as numpy prints it: `(5,)`, `(540, 960, 3)`.
pub fn shape_text(shape: &[usize]) -> String {
    match shape {
        [one] => format!("({one},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(usize::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

fn side(n: usize) -> PyResult<u32> {
    u32::try_from(n)
        .map_err(|_| PyValueError::new_err(format!("an image side of {n} pixels is too large")))
}

impl<'py> HeldItem<'py> {
    fn read(obj: &Bound<'py, PyAny>, at: &str) -> PyResult<HeldItem<'py>> {
        if let Ok(bytes) = obj.cast::<PyBytes>() {
            return Ok(HeldItem::Encoded(bytes.clone()));
        }
        let Ok(array) = obj.cast::<numpy::PyUntypedArray>() else {
            return Err(PyTypeError::new_err(format!(
                "{at} is a {}; larc takes {ACCEPTED}",
                obj.get_type().name()?
            )));
        };
        let py = obj.py();
        if !array.dtype().is_equiv_to(&numpy::dtype::<u8>(py)) {
            return Err(PyTypeError::new_err(format!(
                "{at} has dtype {}; larc takes uint8 images (0–255 per channel): convert with \
                 np.clip(a, 0, 255).astype(np.uint8), or (a * 255).astype(np.uint8) for values in [0, 1]",
                array.dtype()
            )));
        }
        let shape = array.shape().to_vec();
        // A 3-D array is one image (H×W×C), never a stack: N×H×W and H×W×C cannot be told
        // apart by shape, so stacks are 4-D (N×H×W×C) or lists.
        let (count, height, width, channels) = match shape.as_slice() {
            [h, w] => (1, *h, *w, 1),
            [h, w, c @ (1 | 3)] => (1, *h, *w, *c),
            [n, h, w, c @ (1 | 3)] => (*n, *h, *w, *c),
            _ => {
                return Err(PyValueError::new_err(format!(
                    "{at} has shape {}; larc takes {ACCEPTED} (RGBA: drop the alpha channel with a[..., :3]; \
                     a stack of grey images: a list, or N×H×W×1 with a[..., None])",
                    shape_text(&shape)
                )));
            }
        };
        if height == 0 || width == 0 {
            return Err(PyValueError::new_err(format!(
                "{at} has shape {}: an image needs at least one pixel",
                shape_text(&shape)
            )));
        }
        let array = c_contiguous(array)?
            .cast_into::<PyArrayDyn<u8>>()?
            .readonly();
        Ok(HeldItem::Array {
            array,
            count,
            height,
            width,
            channels,
        })
    }
}

/// The format of encoded image bytes, by their signature.
fn encoded_format(data: &[u8]) -> Option<PixelFormat> {
    if data.starts_with(&[0xFF, 0xD8, 0xFF]) {
        Some(PixelFormat::Jpeg)
    } else if data.starts_with(b"\x89PNG\r\n\x1a\n") {
        Some(PixelFormat::Png)
    } else {
        None
    }
}

/// The kernels' frame of image `index` of `traversal`: the pixels copied into it, its size
/// from the array's shape or the encoded image's header.
pub fn frame(traversal: &str, index: u32, pixels: Pixels<'_>) -> anyhow::Result<Frame> {
    let (format, width, height, data) = match pixels {
        Pixels::Raw {
            format,
            width,
            height,
            data,
        } => (format, width, height, data),
        Pixels::Encoded(data) => {
            let Some(format) = encoded_format(data) else {
                anyhow::bail!(
                    "{traversal}[{index}]: bytes that are neither a JPEG nor a PNG (larc decodes those two; pass other images as numpy arrays)"
                );
            };
            let (w, h) = pixels::compressed_dimensions(format, data)
                .map_err(|e| anyhow::anyhow!("{traversal}[{index}]: {e}"))?;
            (format, w, h, data)
        }
    };
    Ok(Frame {
        traversal: traversal.to_owned(),
        frame_index: index,
        timestamp_ns: 0,
        source: String::new(),
        topic: None,
        message_index: u64::from(index),
        width,
        height,
        format,
        data: data.to_vec(),
    })
}

/// Calls `each` with the frames of `images` a batch of [`FRAME_BATCH`] at a time, frame
/// indices from 0, as the kernels read a frames table.
pub fn batches(
    traversal: &str,
    images: &[Pixels<'_>],
    mut each: impl FnMut(&[Frame]) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    for (b, chunk) in images.chunks(FRAME_BATCH).enumerate() {
        // Copied in parallel, as the kernels then work on them.
        let frames = chunk
            .par_iter()
            .enumerate()
            .map(|(i, p)| frame(traversal, index(b * FRAME_BATCH + i)?, *p))
            .collect::<anyhow::Result<Vec<Frame>>>()?;
        each(&frames)?;
    }
    Ok(())
}

/// A frame index.
pub fn index(i: usize) -> anyhow::Result<u32> {
    u32::try_from(i).map_err(|_| anyhow::anyhow!("more than {} images", u32::MAX))
}

/// `larc.read_image(source, mode="rgb")`: an image file or encoded bytes, decoded as larc
/// decodes recorded frames (JPEG with zune-jpeg, grey straight from the JPEG's luma), as a
/// numpy array: H×W×3 (`rgb`) or H×W (`gray`).
#[pyfunction]
#[pyo3(signature = (source, mode = "rgb"))]
pub fn read_image<'py>(
    py: Python<'py>,
    source: &Bound<'py, PyAny>,
    mode: &str,
) -> PyResult<Bound<'py, PyAny>> {
    let gray = match mode {
        "rgb" => false,
        "gray" | "grey" => true,
        other => {
            return Err(PyValueError::new_err(format!(
                "mode `{other}`: expected \"rgb\" or \"gray\""
            )));
        }
    };
    let (data, name) = if let Ok(bytes) = source.cast::<PyBytes>() {
        (bytes.as_bytes().to_vec(), "image bytes".to_owned())
    } else {
        let path: std::path::PathBuf = source.extract().map_err(|_| {
            PyTypeError::new_err("source: give a path (str or os.PathLike) or the image's bytes")
        })?;
        let name = path.display().to_string();
        let data = std::fs::read(&path)
            .map_err(|e| larc_error(&anyhow::anyhow!("{name}: cannot read: {e}"), &[]))?;
        (data, name)
    };
    let decoded = py.detach(|| -> anyhow::Result<(Vec<u8>, usize, usize)> {
        let Some(format) = encoded_format(&data) else {
            anyhow::bail!("{name}: neither a JPEG nor a PNG (larc decodes those two)");
        };
        let (w, h) = pixels::compressed_dimensions(format, &data)
            .map_err(|e| anyhow::anyhow!("{name}: {e}"))?;
        if gray {
            let g = pixels::decode_gray(format, w, h, &data)
                .map_err(|e| anyhow::anyhow!("{name}: {e}"))?;
            Ok((g.pixels, g.height as usize, g.width as usize))
        } else {
            let c = pixels::decode_rgb(format, w, h, &data)
                .map_err(|e| anyhow::anyhow!("{name}: {e}"))?;
            Ok((c.pixels, c.height as usize, c.width as usize))
        }
    });
    let (values, h, w) = decoded.map_err(|e| larc_error(&e, &[]))?;
    let flat = numpy::PyArray1::from_vec(py, values);
    if gray {
        Ok(flat.reshape([h, w])?.into_any())
    } else {
        Ok(flat.reshape([h, w, 3])?.into_any())
    }
}

/// The array itself when it is C-contiguous (read in place), else a C-contiguous copy made by
/// numpy (`numpy.ascontiguousarray`).
pub(crate) fn c_contiguous<'py>(
    a: &Bound<'py, numpy::PyUntypedArray>,
) -> PyResult<Bound<'py, numpy::PyUntypedArray>> {
    if a.is_c_contiguous() {
        return Ok(a.clone());
    }
    a.py()
        .import("numpy")?
        .call_method1("ascontiguousarray", (a,))?
        .cast_into::<numpy::PyUntypedArray>()
        .map_err(Into::into)
}
