//! larc's own data: a deterministic generator of synthetic robot routes, and readers for the
//! public dataset layouts users bring.
//!
//! # Synthetic data
//!
//! [`generate`] renders a small world of rooms, corridors and a garden — procedural textures,
//! posters, doors, furniture and plants, nothing downloaded — by ray casting at the thesis'
//! 640 × 480, and writes what a robot would record: ROS 2 `sensor_msgs/msg/CompressedImage`
//! messages in MCAP files, plus a [`Manifest`] and ground truth from the known camera poses.
//! It imitates both experiments of the thesis:
//!
//! * the kidnapping set of §3.2: 8 rooms × 4 positions × 69-image 360° panoramas (the camera
//!   turns 360/69° between images), split into two partitions of two positions per room;
//! * the route set of §4.2: 3 settings (computer labs, faculty offices, a garden) × 3
//!   traversals of approximately the same route, each with its own lateral offset, speed
//!   profile (so frame counts differ), lighting and a few moved objects; ground truth maps each
//!   query frame to the reference frames at the same place along the route.
//!
//! Places share the common elements of thesis §3.1 (the same door knobs, switches, ceiling
//! lights… in every room) and differ in the rest (wall and floor materials, posters, boards,
//! book spines, screens, furniture), and every surface carries enough fine texture for a DoG
//! detector. [`render_view`] draws any pose of any world, for tests; [`Generator`] renders single
//! files. Output is byte-identical for the same [`Size`] and seed whatever the rayon thread
//! count (on one platform: the C maths library's `sin`/`atan` may differ in the last bit
//! elsewhere, which [`GENERATOR_VERSION`] does not capture).
//!
//! See `datasets/README.md` for the folder layout and the manifest format.
//!
//! # Public datasets
//!
//! [`detect_layout`] recognises a folder: frame-aligned traversal folders (Gardens Point
//! Walking, Nordland), place folders (kidnapping panoramas), a single sequence (RTAB-Map's
//! loop sequence), MCAP files, or a synthetic folder; [`GroundTruth`] reads a matches CSV
//! (`query,reference`) or RTAB-Map's `samples_GT.bmp`.
//!
//! Unlike the stages, this crate does file I/O: it writes the generated files and lists and
//! reads dataset folders. It decodes no frames; the pipeline does.

mod error;
mod generate;
mod ground_truth;
mod layout;
mod mcap_out;
mod render;
mod rng;
mod route;
mod scenes;
mod texgen;
mod texture;
mod world;

pub use error::{Error, Result};
pub use generate::{
    CameraInfo, FRAME_PERIOD_NS, GENERATOR_VERSION, Generator, GroundTruthEntry, JPEG_QUALITY,
    MANIFEST_FORMAT, Manifest, PanoramaEntry, PanoramaPlan, Plan, Role, Size, TOLERANCE_M,
    TraversalEntry, TraversalPlan, generate, manifest_files, plan, worlds,
};
pub use ground_truth::GroundTruth;
pub use layout::{
    GroundTruthFile, GroundTruthKind, IMAGE_EXTENSIONS, ImageFolder, Layout, LayoutKind, Place,
    detect_layout, list_images, natural_cmp, read_layout,
};
pub use mcap_out::{FRAME_ID, SCHEMA_NAME, SCHEMA_TEXT, TOPIC};
pub use render::{Camera, Pose, render, render_view};
pub use route::RouteFrame;
pub use world::{Lighting, World};

/// Names of the eight kidnapping rooms, in the thesis' order (§3.2, Figure 3.2).
pub const ROOMS: [&str; 8] = scenes::rooms::ROOMS;
/// Names of the three route settings (§4.2).
pub const SETTINGS: [&str; 3] = scenes::settings::SETTINGS;
