//! `larc.Localizer`: live localisation against a run's map, one image at a time, the same as
//! `larc localize` without Zenoh: [`larc_runner::live::Map`] and
//! [`larc_runner::live::Localizer`], which `larc localize` calls per frame too.

use std::path::PathBuf;
use std::sync::Mutex;

use larc_runner::live::{self, Map};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::error::larc_error;
use crate::images::{self, Held};

self_cell::self_cell!(
    /// A map and the filter over it (which borrows the map), in one value.
    struct LiveCell {
        owner: Map,
        #[not_covariant]
        dependent: Filter,
    }
);

/// The filter's type constructor for `self_cell`.
type Filter<'m> = live::Localizer<'m>;

/// Localises images one at a time against a run's map (`larc localize` without Zenoh).
///
/// `Localizer(map_run)` loads the map of a run folder (robust, baseline or thesis profile)
/// and its HMM; `observe(image)` localises the next image of the robot's camera (a numpy
/// `uint8` array, H×W or H×W×3, or JPEG/PNG bytes) and returns its `Estimate`. Fed the frames
/// of a traversal in order, the estimates are the `route` run of the map run's posteriors for
/// that traversal, step for step, unless the observations stop fitting the belief: with
/// `relocalise_after` (nats, default ln 10⁴) a kidnapped robot's belief is handed over to a
/// filter started afresh when the images fit it decisively better (`Estimate.relocalised`);
/// `None` never relocalises, as
/// the offline route run.
#[pyclass(name = "Localizer", module = "larc")]
pub struct PyLocalizer {
    cell: Mutex<LiveCell>,
    run: PathBuf,
    locations: usize,
    hmm_source: String,
    /// What the relocaliser weighs its evidence under (`None`: it never relocalises).
    relocalise_source: Option<String>,
    /// The next image's place in the camera's stream (advanced by frames predicted across).
    next_index: u32,
}

impl PyLocalizer {
    fn lock(&self) -> std::sync::MutexGuard<'_, LiveCell> {
        self.cell.lock().unwrap_or_else(|e| e.into_inner())
    }
}

#[pymethods]
impl PyLocalizer {
    #[new]
    #[pyo3(signature = (map_run, relocalise_after = Some(larc_hmm::DEFAULT_LOST_AFTER)))]
    fn new(
        py: Python<'_>,
        map_run: PathBuf,
        relocalise_after: Option<f64>,
    ) -> PyResult<PyLocalizer> {
        let run = map_run.clone();
        let cell = py
            .detach(|| -> anyhow::Result<LiveCell> {
                let map = Map::load(&run)?;
                Ok(LiveCell::try_new(map, |m| {
                    live::Localizer::new(m)?.relocalise_after(relocalise_after)
                })?)
            })
            .map_err(|e| larc_error(&e, &[]))?;
        let (locations, hmm_source) = (
            cell.borrow_owner().catalog.len(),
            cell.borrow_owner().hmm_source.clone(),
        );
        let relocalise_source =
            relocalise_after.map(|_| cell.borrow_owner().lost_model_source.clone());
        Ok(PyLocalizer {
            cell: Mutex::new(cell),
            run: map_run,
            locations,
            hmm_source,
            relocalise_source,
            next_index: 0,
        })
    }

    /// Localises the next image: a numpy uint8 array (H×W grey, H×W×3 RGB) or encoded
    /// JPEG/PNG bytes (decoded as larc decodes recorded frames).
    fn observe(&mut self, py: Python<'_>, image: &Bound<'_, PyAny>) -> PyResult<Estimate> {
        let held = Held::read(image, "image")?;
        let pixels = held.pixels()?;
        let [one] = pixels.as_slice() else {
            return Err(PyValueError::new_err(format!(
                "image: observe takes one image, not {}",
                pixels.len()
            )));
        };
        let index = self.next_index;
        let cell = &self.cell;
        let estimate = py
            .detach(|| -> anyhow::Result<live::Estimate> {
                let frame = images::frame("live", index, *one)?;
                let receive_ns = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0, |d| i64::try_from(d.as_nanos()).unwrap_or(i64::MAX));
                let mut cell = cell.lock().unwrap_or_else(|e| e.into_inner());
                Ok(cell.with_dependent_mut(|_, l| l.step(&frame, "python", receive_ns))?)
            })
            .map_err(|e| larc_error(&e, &[]))?;
        self.next_index = index.wrapping_add(1);
        Ok(Estimate::from(estimate))
    }

    /// Predicts across `frames` images that will not be observed (lost, skipped): the robot
    /// moved while they passed.
    #[pyo3(signature = (frames = 1))]
    fn predict(&mut self, frames: u32) {
        self.lock()
            .with_dependent_mut(|_, l| l.predict_frames(u64::from(frames)));
        self.next_index = self.next_index.wrapping_add(frames);
    }

    /// Back to the uniform belief (a robot put somewhere else).
    fn reset(&mut self) {
        self.lock().with_dependent_mut(|_, l| l.reset());
        self.next_index = 0;
    }

    /// Locations of the map.
    #[getter]
    fn locations(&self) -> usize {
        self.locations
    }

    /// Which HMM filters: the run's `[hmm]` as given, or the model it learned.
    #[getter]
    fn hmm(&self) -> String {
        self.hmm_source.clone()
    }

    /// What the relocaliser weighs the evidence that the robot was moved under: the filter's
    /// calibration, or for a thesis map the calibration of the map run's query scores learned
    /// at load; `None` with `relocalise_after=None`.
    #[getter]
    fn relocalise(&self) -> Option<String> {
        self.relocalise_source.clone()
    }

    fn __repr__(&self) -> String {
        format!(
            "Localizer({:?}: {} locations, filtering with {})",
            self.run.display().to_string(),
            self.locations,
            self.hmm_source
        )
    }
}

/// The filtered location estimate of one image (`larc localize`'s estimate without its
/// transport stamps).
#[pyclass(module = "larc", frozen, get_all)]
pub struct Estimate {
    /// Images localised since the start or the last reset (0-based).
    seq: u64,
    /// The image's place in the camera's stream.
    frame_index: u32,
    /// The most probable location (argmax of the belief; ties: lowest id).
    location: u32,
    /// Its reference traversal and first frame.
    reference_traversal: String,
    reference_frame: u32,
    /// Capture time of that reference frame, when the map run has its frames table.
    reference_timestamp_ns: Option<i64>,
    /// Its probability.
    probability: f64,
    /// Positional entropy of the belief in bits (thesis eq. 4.2).
    entropy: f64,
    /// Entropy within the peak window around the argmax, in bits.
    peak_entropy: f64,
    /// The most probable locations: (location, traversal, frame, probability), best first.
    top: Vec<(u32, String, u32, f64)>,
    /// Keypoints and words found in the image (thesis profile; 0 for a whole-image channel).
    keypoints: u32,
    words: u32,
    /// Computing time of this image, pixels to estimate.
    processing_ns: u64,
    /// The belief was handed over at this image to a filter started afresh a few images ago,
    /// which explained them decisively better (a kidnapped robot).
    relocalised: bool,
    /// The evidence so far that the robot is not where the belief says, nats.
    lost_evidence: f64,
}

impl From<live::Estimate> for Estimate {
    fn from(e: live::Estimate) -> Estimate {
        Estimate {
            seq: e.seq,
            frame_index: e.frame_index,
            location: e.location,
            reference_traversal: e.reference_traversal,
            reference_frame: e.reference_frame,
            reference_timestamp_ns: e.reference_timestamp_ns,
            probability: e.probability,
            entropy: e.entropy,
            peak_entropy: e.peak_entropy,
            top: e
                .top
                .into_iter()
                .map(|t| (t.location, t.traversal, t.frame, t.probability))
                .collect(),
            keypoints: e.keypoints,
            words: e.words,
            processing_ns: e.processing_ns,
            relocalised: e.relocalised,
            lost_evidence: e.lost_evidence,
        }
    }
}

#[pymethods]
impl Estimate {
    fn __repr__(&self) -> String {
        format!(
            "Estimate(frame {}: location {} = {} frame {}, p = {:.3}, entropy {:.2} bits)",
            self.frame_index,
            self.location,
            self.reference_traversal,
            self.reference_frame,
            self.probability,
            self.entropy
        )
    }
}
