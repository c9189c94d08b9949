use std::path::PathBuf;

/// Everything that can go wrong generating or reading a data set.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: writing MCAP: {source}", path.display())]
    Mcap {
        path: PathBuf,
        source: mcap::McapError,
    },
    #[error("{file}: encoding frame {frame} as JPEG: {source}")]
    Encode {
        file: String,
        frame: usize,
        source: image::ImageError,
    },
    #[error("{file}: serialising frame {frame} as CDR: {problem}")]
    Cdr {
        file: String,
        frame: usize,
        problem: String,
    },
    #[error("{}: manifest: {problem}", path.display())]
    Manifest { path: PathBuf, problem: String },
    #[error("{}: {problem}", path.display())]
    Layout { path: PathBuf, problem: String },
    #[error("{}:{line}: {problem}", path.display())]
    Csv {
        path: PathBuf,
        line: usize,
        problem: String,
    },
    #[error("{}: not a supported ground-truth BMP: {problem}", path.display())]
    Bmp { path: PathBuf, problem: String },
    #[error("`{file}` is not a file of this data set; its files are {}", files.join(", "))]
    UnknownFile { file: String, files: Vec<String> },
}

/// Result with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

pub(crate) fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> Error {
    let path = path.into();
    move |source| Error::Io { path, source }
}
