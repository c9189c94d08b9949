//! The dataset layouts users have on disk, recognised from a folder.
//!
//! | layout | what it looks like | example |
//! |---|---|---|
//! | [`Layout::Synthetic`] | a folder with larc's `manifest.json` | `larc demo` output |
//! | [`Layout::Traversals`] | sub-folders of images, one per traversal of a route | Gardens Point `day_left/Image000.jpg`…, Nordland `summer/`, `winter/`… |
//! | [`Layout::Places`] | sub-folders of images, one per place (or per place, sub-folders per panorama) | kidnapping panoramas |
//! | [`Layout::Sequence`] | one folder of images (directly, or as the only sub-folder) | RTAB-Map `sequence/1.jpg`… with `samples_GT.bmp` |
//! | [`Layout::Mcap`] | `.mcap` files | robot recordings |
//!
//! Image sub-folders with equal image counts are taken as frame-aligned traversals (frame *i*
//! of one is frame *i* of the others), as in Gardens Point and Nordland; with different counts
//! they are traversals when a matches CSV sits next to them, and places otherwise. A places
//! folder whose panoramas happen to have equal counts can be read as places with
//! [`read_layout`]. Ground-truth files in the folder are listed: CSV files whose header names
//! `query` and `reference`, and BMP files (RTAB-Map's match matrix).
//!
//! Images are `.jpg`, `.jpeg` and `.png` files, in natural order (`2.jpg` before `10.jpg`);
//! the frame index is the position in that order.

use std::cmp::Ordering;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result, io};
use crate::generate::Manifest;
use crate::ground_truth::GroundTruth;

/// File extensions read as frames.
pub const IMAGE_EXTENSIONS: [&str; 3] = ["jpg", "jpeg", "png"];

/// A folder of frames in natural order.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ImageFolder {
    /// The folder's name (the traversal or panorama name).
    pub name: String,
    pub dir: PathBuf,
    pub images: Vec<PathBuf>,
}

impl ImageFolder {
    pub fn len(&self) -> usize {
        self.images.len()
    }

    pub fn is_empty(&self) -> bool {
        self.images.is_empty()
    }
}

/// One place and its panoramas (image sets taken there).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Place {
    pub name: String,
    pub panoramas: Vec<ImageFolder>,
}

/// Kind of a ground-truth file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GroundTruthKind {
    /// `query,reference` rows.
    Csv,
    /// A match-matrix image (RTAB-Map `samples_GT.bmp`).
    Bmp,
}

/// A ground-truth file found in a dataset folder.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GroundTruthFile {
    pub path: PathBuf,
    pub kind: GroundTruthKind,
}

impl GroundTruthFile {
    pub fn read(&self) -> Result<GroundTruth> {
        match self.kind {
            GroundTruthKind::Csv => GroundTruth::read_csv(&self.path),
            GroundTruthKind::Bmp => GroundTruth::read_bmp(&self.path),
        }
    }
}

/// A recognised dataset folder.
#[derive(Clone, Debug, PartialEq)]
pub enum Layout {
    /// larc's synthetic data set; files are named in the manifest, relative to `root`.
    Synthetic { root: PathBuf, manifest: Manifest },
    /// Traversals of one route, one image folder each. `frame_aligned`: equal frame counts, frame
    /// *i* shows the same place in every traversal (use [`GroundTruth::aligned`]).
    Traversals {
        root: PathBuf,
        traversals: Vec<ImageFolder>,
        frame_aligned: bool,
        ground_truth: Vec<GroundTruthFile>,
    },
    /// Places, each with one or more panoramas.
    Places { root: PathBuf, places: Vec<Place> },
    /// A single traversal, with any ground truth found beside it.
    Sequence {
        root: PathBuf,
        traversal: ImageFolder,
        ground_truth: Vec<GroundTruthFile>,
    },
    /// MCAP recordings.
    Mcap { root: PathBuf, files: Vec<PathBuf> },
}

/// The layouts, for choosing one explicitly.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LayoutKind {
    Synthetic,
    Traversals,
    Places,
    Sequence,
    Mcap,
}

impl LayoutKind {
    pub const ALL: [LayoutKind; 5] = [
        LayoutKind::Synthetic,
        LayoutKind::Traversals,
        LayoutKind::Places,
        LayoutKind::Sequence,
        LayoutKind::Mcap,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            LayoutKind::Synthetic => "synthetic",
            LayoutKind::Traversals => "traversals",
            LayoutKind::Places => "places",
            LayoutKind::Sequence => "sequence",
            LayoutKind::Mcap => "mcap",
        }
    }
}

impl std::fmt::Display for LayoutKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for LayoutKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        LayoutKind::ALL
            .into_iter()
            .find(|k| k.as_str().eq_ignore_ascii_case(s))
            .ok_or_else(|| {
                format!(
                    "unknown layout `{s}`; expected one of {}",
                    LayoutKind::ALL.map(|k| k.as_str()).join(", ")
                )
            })
    }
}

impl Layout {
    pub fn kind(&self) -> LayoutKind {
        match self {
            Layout::Synthetic { .. } => LayoutKind::Synthetic,
            Layout::Traversals { .. } => LayoutKind::Traversals,
            Layout::Places { .. } => LayoutKind::Places,
            Layout::Sequence { .. } => LayoutKind::Sequence,
            Layout::Mcap { .. } => LayoutKind::Mcap,
        }
    }
}

const SUPPORTED: &str = "supported: a larc synthetic folder (manifest.json); sub-folders of .jpg/.jpeg/.png images, one per traversal \
(frame-aligned like Gardens Point and Nordland, or with a query,reference CSV) or one per place; a single folder of images \
(optionally with a ground-truth CSV or BMP beside it); .mcap files";

fn is_image(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| IMAGE_EXTENSIONS.iter().any(|x| x.eq_ignore_ascii_case(e)))
}

fn has_ext(p: &Path, ext: &str) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case(ext))
}

fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// Natural order of file names: `2.jpg` before `10.jpg`, `Image009` before `Image010`.
pub fn natural_cmp(a: &Path, b: &Path) -> Ordering {
    larc_schemas::frames::natural_cmp(&file_name(a), &file_name(b)).then_with(|| a.cmp(b))
}

struct Listing {
    dirs: Vec<PathBuf>,
    files: Vec<PathBuf>,
}

fn list(dir: &Path) -> Result<Listing> {
    let mut dirs = Vec::new();
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io(dir))? {
        let entry = entry.map_err(io(dir))?;
        let p = entry.path();
        if file_name(&p).starts_with('.') {
            continue;
        }
        if p.is_dir() {
            dirs.push(p);
        } else {
            files.push(p);
        }
    }
    dirs.sort_by(|a, b| natural_cmp(a, b));
    files.sort_by(|a, b| natural_cmp(a, b));
    Ok(Listing { dirs, files })
}

/// The images directly in a folder, in natural order.
pub fn list_images(dir: &Path) -> Result<Vec<PathBuf>> {
    Ok(list(dir)?
        .files
        .into_iter()
        .filter(|p| is_image(p))
        .collect())
}

fn image_folder(dir: &Path) -> Result<ImageFolder> {
    Ok(ImageFolder {
        name: file_name(dir),
        dir: dir.to_path_buf(),
        images: list_images(dir)?,
    })
}

/// CSVs with a `query`/`reference` header and BMPs in a folder.
fn ground_truth_files(files: &[PathBuf]) -> Vec<GroundTruthFile> {
    files
        .iter()
        .filter_map(|p| {
            if has_ext(p, "bmp") {
                return Some(GroundTruthFile {
                    path: p.clone(),
                    kind: GroundTruthKind::Bmp,
                });
            }
            if has_ext(p, "csv") {
                let text = std::fs::read_to_string(p).ok()?;
                let header = text
                    .lines()
                    .find(|l| !l.trim().is_empty() && !l.trim_start().starts_with('#'))?
                    .to_ascii_lowercase();
                let cols: Vec<&str> = header.split(',').map(str::trim).collect();
                if cols.contains(&"query") && cols.contains(&"reference") {
                    return Some(GroundTruthFile {
                        path: p.clone(),
                        kind: GroundTruthKind::Csv,
                    });
                }
            }
            None
        })
        .collect()
}

/// What a folder holds, for deciding and for error messages.
struct Survey {
    root: PathBuf,
    listing: Listing,
    /// Sub-folders with images directly inside.
    image_dirs: Vec<ImageFolder>,
    /// Sub-folders without images of their own but with image sub-folders.
    nested: Vec<Place>,
    root_images: Vec<PathBuf>,
    mcaps: Vec<PathBuf>,
    ground_truth: Vec<GroundTruthFile>,
    manifest: Option<std::result::Result<Manifest, String>>,
}

fn survey(root: &Path) -> Result<Survey> {
    let listing = list(root)?;
    let mut image_dirs = Vec::new();
    let mut nested = Vec::new();
    for d in &listing.dirs {
        let f = image_folder(d)?;
        if !f.is_empty() {
            image_dirs.push(f);
            continue;
        }
        let mut panoramas = Vec::new();
        for sub in list(d)?.dirs {
            let s = image_folder(&sub)?;
            if !s.is_empty() {
                panoramas.push(s);
            }
        }
        if !panoramas.is_empty() {
            nested.push(Place {
                name: file_name(d),
                panoramas,
            });
        }
    }
    let root_images = listing
        .files
        .iter()
        .filter(|p| is_image(p))
        .cloned()
        .collect();
    let mcaps = listing
        .files
        .iter()
        .filter(|p| has_ext(p, "mcap"))
        .cloned()
        .collect();
    let ground_truth = ground_truth_files(&listing.files);
    let manifest_path = root.join("manifest.json");
    let manifest = manifest_path
        .is_file()
        .then(|| Manifest::read(root).map_err(|e| e.to_string()));
    Ok(Survey {
        root: root.to_path_buf(),
        listing,
        image_dirs,
        nested,
        root_images,
        mcaps,
        ground_truth,
        manifest,
    })
}

impl Survey {
    fn describe(&self) -> String {
        let mut parts = Vec::new();
        if self.listing.dirs.is_empty() {
            parts.push("no sub-folders".to_owned());
        } else {
            let names: Vec<String> = self
                .listing
                .dirs
                .iter()
                .take(8)
                .map(|d| file_name(d))
                .collect();
            let more = if self.listing.dirs.len() > 8 {
                ", …"
            } else {
                ""
            };
            parts.push(format!(
                "{} sub-folder(s) ({}{more}), {} with images",
                self.listing.dirs.len(),
                names.join(", "),
                self.image_dirs.len()
            ));
        }
        let mut exts: Vec<(String, usize)> = Vec::new();
        for f in &self.listing.files {
            let e = f
                .extension()
                .map(|e| e.to_string_lossy().to_ascii_lowercase())
                .unwrap_or_else(|| "(none)".into());
            match exts.iter_mut().find(|(x, _)| *x == e) {
                Some((_, n)) => *n += 1,
                None => exts.push((e, 1)),
            }
        }
        if exts.is_empty() {
            parts.push("no files".to_owned());
        } else {
            parts.push(format!(
                "files: {}",
                exts.iter()
                    .map(|(e, n)| format!("{n} .{e}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            ));
        }
        if let Some(Err(e)) = &self.manifest {
            parts.push(format!("a manifest.json that is not larc's ({e})"));
        }
        parts.join("; ")
    }

    fn fail(&self, what: &str) -> Error {
        Error::Layout {
            path: self.root.clone(),
            problem: format!("{what}; found {}; {SUPPORTED}", self.describe()),
        }
    }

    fn synthetic(self) -> Result<Layout> {
        match self.manifest {
            Some(Ok(manifest)) => Ok(Layout::Synthetic {
                root: self.root,
                manifest,
            }),
            _ => Err(self.fail("not a larc synthetic data set (no valid manifest.json)")),
        }
    }

    fn traversals(self) -> Result<Layout> {
        if self.image_dirs.is_empty() {
            return Err(self.fail("no traversal folders (sub-folders with images)"));
        }
        let n = self.image_dirs[0].len();
        let frame_aligned =
            self.image_dirs.len() > 1 && self.image_dirs.iter().all(|t| t.len() == n);
        Ok(Layout::Traversals {
            root: self.root,
            traversals: self.image_dirs,
            frame_aligned,
            ground_truth: self.ground_truth,
        })
    }

    fn places(self) -> Result<Layout> {
        let mut places: Vec<Place> = self
            .image_dirs
            .into_iter()
            .map(|f| Place {
                name: f.name.clone(),
                panoramas: vec![f],
            })
            .collect();
        places.extend(self.nested);
        if places.is_empty() {
            return Err(Error::Layout {
                path: self.root.clone(),
                problem: format!(
                    "no place folders (sub-folders with images, or with image sub-folders); {SUPPORTED}"
                ),
            });
        }
        places.sort_by(|a, b| larc_schemas::frames::natural_cmp(&a.name, &b.name));
        Ok(Layout::Places {
            root: self.root,
            places,
        })
    }

    fn sequence(self) -> Result<Layout> {
        if !self.root_images.is_empty() {
            let traversal = ImageFolder {
                name: file_name(&self.root),
                dir: self.root.clone(),
                images: self.root_images,
            };
            return Ok(Layout::Sequence {
                root: self.root,
                traversal,
                ground_truth: self.ground_truth,
            });
        }
        if self.image_dirs.len() == 1 {
            let mut dirs = self.image_dirs;
            let traversal = dirs.remove(0);
            return Ok(Layout::Sequence {
                root: self.root,
                traversal,
                ground_truth: self.ground_truth,
            });
        }
        Err(self.fail(
            "not a single image sequence (images in the folder, or exactly one image sub-folder)",
        ))
    }

    fn mcap(self) -> Result<Layout> {
        if self.mcaps.is_empty() {
            return Err(self.fail("no .mcap files"));
        }
        Ok(Layout::Mcap {
            root: self.root,
            files: self.mcaps,
        })
    }
}

/// Recognises the dataset layout of a folder (or an `.mcap` / `manifest.json` file).
pub fn detect_layout(path: &Path) -> Result<Layout> {
    if let Some(l) = file_layout(path)? {
        return Ok(l);
    }
    let s = survey(path)?;
    if matches!(s.manifest, Some(Ok(_))) {
        return s.synthetic();
    }
    if s.image_dirs.len() + s.nested.len() >= 2 {
        let n = s.image_dirs.first().map_or(0, ImageFolder::len);
        let equal = s.nested.is_empty() && s.image_dirs.iter().all(|t| t.len() == n);
        let csv = s
            .ground_truth
            .iter()
            .any(|g| g.kind == GroundTruthKind::Csv);
        return if equal || (s.nested.is_empty() && csv) {
            s.traversals()
        } else {
            s.places()
        };
    }
    if !s.root_images.is_empty() || s.image_dirs.len() == 1 {
        return s.sequence();
    }
    if s.nested.len() == 1 {
        return s.places();
    }
    if !s.mcaps.is_empty() {
        return s.mcap();
    }
    Err(s.fail("no dataset recognised"))
}

/// Reads a folder as the given layout, for when detection would choose another one (for
/// example places whose panoramas all have the same number of images).
pub fn read_layout(path: &Path, kind: LayoutKind) -> Result<Layout> {
    if let Some(l) = file_layout(path)?
        && l.kind() == kind
    {
        return Ok(l);
    }
    let s = survey(path)?;
    match kind {
        LayoutKind::Synthetic => s.synthetic(),
        LayoutKind::Traversals => s.traversals(),
        LayoutKind::Places => s.places(),
        LayoutKind::Sequence => s.sequence(),
        LayoutKind::Mcap => s.mcap(),
    }
}

/// Layouts given as a single file; `None` for folders.
fn file_layout(path: &Path) -> Result<Option<Layout>> {
    let md = std::fs::metadata(path).map_err(|e| Error::Layout {
        path: path.to_path_buf(),
        problem: format!("cannot open ({e}); expected a dataset folder or an .mcap file"),
    })?;
    if md.is_dir() {
        return Ok(None);
    }
    let root = path.parent().map(Path::to_path_buf).unwrap_or_default();
    if has_ext(path, "mcap") {
        return Ok(Some(Layout::Mcap {
            root,
            files: vec![path.to_path_buf()],
        }));
    }
    if file_name(path) == "manifest.json" {
        let manifest = Manifest::read(path)?;
        return Ok(Some(Layout::Synthetic { root, manifest }));
    }
    Err(Error::Layout {
        path: path.to_path_buf(),
        problem: format!("is a file, not a dataset folder; {SUPPORTED}"),
    })
}
