//! Shift-HOG: a whole-image histogram of oriented gradients compared over a few block shifts.
//!
//! # The descriptor ([`HogDescriber::describe`])
//!
//! 1. The grey frame is resized to the working size, 128 × 64 by default, aspect ignored
//!    (area average when shrinking, bilinear when enlarging, per axis: [`crate::preprocess`]),
//!    so a 64 × 32 camera and a 960 × 540 one give descriptors of the same grid.
//! 2. Global histogram equalisation, as OpenCV's `equalizeHist` ([`ShiftHogParams::equalise`]):
//!    it maps a dark night frame and a bright day frame of the same place to nearly the same
//!    intensities, and any strictly increasing change of the levels (a gain, a gamma) to the
//!    identical image.
//! 3. Square-root gamma `g = √(I / 255)` ([`ShiftHogParams::sqrt_gamma`]; Dalal & Triggs §6.2).
//! 4. Centred gradients on interior pixels only: `gx = g[y][x+1] − g[y][x−1]`,
//!    `gy = g[y+1][x] − g[y−1][x]`, magnitude `m = hypot(gx, gy)`, unsigned orientation
//!    `θ = atan2(gy, gx) mod π`.
//! 5. Cells of 8 × 8 pixels, 9 orientation bins centred on `(k + ½)·π/9`; each pixel votes
//!    `m` into its own cell, shared linearly between the two nearest bins
//!    (`a = 9θ/π − ½`: `m(1 − f)` to bin `⌊a⌋ mod 9`, `m f` to the next, `f = a − ⌊a⌋`).
//! 6. Blocks of 2 × 2 cells at a stride of one cell (7 × 15 blocks): the 36 values of the four
//!    cells, row by row, divided by their L2 norm + 10⁻⁶ (no clipping, unlike Dalal & Triggs'
//!    L2-Hys: clipping was measured to lose night matches). 7 · 15 · 36 = 3,780 values, and the
//!    energy `e = ‖v‖²` of each block (1 for a block with gradients, 0 for a flat one).
//!
//! # The similarity ([`ShiftHog::similarity`])
//!
//! The best, over block shifts `dx ∈ −3..=3`, `dy ∈ −1..=1`, of the correlation of the
//! overlapping blocks, normalised by their energies, minus a penalty per vertical shift:
//!
//! `sim(q, r) = max_{dx, dy} Σ_ov ⟨q[y+dy][x+dx], r[y][x]⟩ / (√(Σ_ov e_q · Σ_ov e_r) + 10⁻¹²) − 0.03·|dy|`
//!
//! where "ov" is every reference block `(y, x)` whose partner `(y + dy, x + dx)` exists. The
//! horizontal shifts absorb the lateral offset between two traversals of a path (the left and
//! right sides of Gardens Point), the vertical ones a camera pitched a little differently; the
//! penalty keeps a vertical shift from winning by chance. The similarity is symmetric
//! (`sim(a, b) = sim(b, a)` up to rounding) and at most 1; `sim(a, a) = 1` for any frame with
//! gradients.
//!
//! # Speed
//!
//! A block's value is its four cells divided by the block's norm, so the correlation of two
//! blocks is `(Σ of the four cell correlations) · (1/n_q) · (1/n_r)`. The similarity is
//! computed in that factorised form: per shift, the correlations of the overlapping cells
//! (9 bins × 16 cells × ~7 rows, 3.3 times fewer products than the 3,780-value block
//! vectors), then box sums over the 2 × 2 cells of each block, weighted by the two inverse
//! norms. [`HogReference`] and [`HogQuery`] hold the prepared forms: cells in planar layout
//! (row, bin, column: the inner loops run along a row of cells), inverse block norms, and the
//! overlap energy of every shift precomputed; the query's cell rows and norms are padded with
//! zeros by the largest horizontal shift on each side, so every shift's inner loops have the
//! same length and no bounds to test. A reference takes 5.2 kB (10,000 locations: 52 MB). The
//! pair loop allocates nothing: its scratch lives in the caller ([`ShiftHog::similarities`])
//! or in each rayon worker ([`ShiftHog::score_matrix`], [`ShiftHog::par_similarities`]).
//! Each pair is computed by one thread in one fixed order, so every result is bit-identical
//! for any number of threads.

use larc_schemas::pixels::{GrayImage, RgbImage};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::preprocess::{Resizer, equalisation_lut};
use crate::{Result, invalid, mismatch};

/// Added to a block's L2 norm before dividing (recipe step 6).
pub const BLOCK_NORM_EPSILON: f32 = 1e-6;
/// Added to the energy normaliser of a shift, so two flat frames score 0 rather than NaN.
pub const ENERGY_EPSILON: f32 = 1e-12;
/// Most cells a grid may have (a typo must not ask for megabytes per frame).
const MAX_CELLS: u32 = 4096;

/// Parameters of the shift-HOG descriptor and similarity. `Default` is the recipe measured in
/// the research prototype (issue 17, "recipe E").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ShiftHogParams {
    /// Working width in pixels every frame is resized to (a multiple of `cell_px`).
    pub width_px: u32,
    /// Working height in pixels (a multiple of `cell_px`).
    pub height_px: u32,
    /// Side of a square cell, in working pixels.
    pub cell_px: u32,
    /// Unsigned orientation bins over [0, π).
    pub bins: u32,
    /// Side of a square block, in cells; blocks overlap at a stride of one cell.
    pub block_cells: u32,
    /// Largest horizontal shift tried, in blocks (each way).
    pub shift_x_blocks: u32,
    /// Largest vertical shift tried, in blocks (each way).
    pub shift_y_blocks: u32,
    /// Subtracted from the similarity per block of vertical shift.
    pub shift_y_penalty: f32,
    /// Global histogram equalisation of the working image (as OpenCV's `equalizeHist`).
    pub equalise: bool,
    /// Square-root gamma of the working image before the gradients.
    pub sqrt_gamma: bool,
}

impl Default for ShiftHogParams {
    fn default() -> Self {
        ShiftHogParams {
            width_px: 128,
            height_px: 64,
            cell_px: 8,
            bins: 9,
            block_cells: 2,
            shift_x_blocks: 3,
            shift_y_blocks: 1,
            shift_y_penalty: 0.03,
            equalise: true,
            sqrt_gamma: true,
        }
    }
}

impl ShiftHogParams {
    /// Rejects values no descriptor can be made with, naming the parameter and what is accepted.
    pub fn validate(&self) -> Result<()> {
        if !(2..=64).contains(&self.cell_px) {
            return Err(invalid("cell_px", self.cell_px, "must be 2 to 64 pixels"));
        }
        for (param, side) in [("width_px", self.width_px), ("height_px", self.height_px)] {
            if side == 0 || side > 4096 || !side.is_multiple_of(self.cell_px) {
                return Err(invalid(
                    param,
                    side,
                    format!(
                        "must be a multiple of cell_px = {} up to 4096 pixels",
                        self.cell_px
                    ),
                ));
            }
        }
        if !(1..=64).contains(&self.bins) {
            return Err(invalid("bins", self.bins, "must be 1 to 64 bins"));
        }
        let (cx, cy) = (self.width_px / self.cell_px, self.height_px / self.cell_px);
        if cx * cy > MAX_CELLS {
            return Err(invalid(
                "width_px",
                self.width_px,
                format!(
                    "with height_px = {} and cell_px = {} the grid has {} cells; at most {MAX_CELLS} are supported",
                    self.height_px,
                    self.cell_px,
                    cx * cy
                ),
            ));
        }
        if !(1..=4).contains(&self.block_cells) || self.block_cells > cx.min(cy) {
            return Err(invalid(
                "block_cells",
                self.block_cells,
                format!("must be 1 to 4 cells and fit the {cx} × {cy}-cell grid"),
            ));
        }
        let (bx, by) = (cx - self.block_cells + 1, cy - self.block_cells + 1);
        if self.shift_x_blocks >= bx || self.shift_x_blocks > 16 {
            return Err(invalid(
                "shift_x_blocks",
                self.shift_x_blocks,
                format!("must be below the {bx} block columns (and at most 16)"),
            ));
        }
        if self.shift_y_blocks >= by || self.shift_y_blocks > 16 {
            return Err(invalid(
                "shift_y_blocks",
                self.shift_y_blocks,
                format!("must be below the {by} block rows (and at most 16)"),
            ));
        }
        if !(self.shift_y_penalty.is_finite() && (0.0..=1.0).contains(&self.shift_y_penalty)) {
            return Err(invalid(
                "shift_y_penalty",
                self.shift_y_penalty,
                "must be a similarity in [0, 1] per block of vertical shift",
            ));
        }
        Ok(())
    }

    /// The grid these parameters describe frames on; fails if they do not
    /// [`validate`](Self::validate).
    pub fn layout(&self) -> Result<HogLayout> {
        self.validate()?;
        let cells_x = (self.width_px / self.cell_px) as usize;
        let cells_y = (self.height_px / self.cell_px) as usize;
        let block = self.block_cells as usize;
        Ok(HogLayout {
            width_px: self.width_px as usize,
            height_px: self.height_px as usize,
            cell_px: self.cell_px as usize,
            bins: self.bins as usize,
            cells_x,
            cells_y,
            block_cells: block,
            blocks_x: (cells_x + 1).saturating_sub(block),
            blocks_y: (cells_y + 1).saturating_sub(block),
        })
    }
}

/// The grid of a shift-HOG descriptor: default 128 × 64 pixels, 16 × 8 cells of 9 bins,
/// 15 × 7 blocks of 2 × 2 cells. Made only from validated parameters
/// ([`ShiftHogParams::layout`]), so every size in it is consistent and small.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct HogLayout {
    width_px: usize,
    height_px: usize,
    cell_px: usize,
    bins: usize,
    cells_x: usize,
    cells_y: usize,
    block_cells: usize,
    blocks_x: usize,
    blocks_y: usize,
}

impl HogLayout {
    /// Working width in pixels.
    pub fn width_px(&self) -> usize {
        self.width_px
    }

    /// Working height in pixels.
    pub fn height_px(&self) -> usize {
        self.height_px
    }

    /// Side of a cell in working pixels.
    pub fn cell_px(&self) -> usize {
        self.cell_px
    }

    /// Orientation bins per cell.
    pub fn bins(&self) -> usize {
        self.bins
    }

    /// Cell columns (default 16).
    pub fn cells_x(&self) -> usize {
        self.cells_x
    }

    /// Cell rows (default 8).
    pub fn cells_y(&self) -> usize {
        self.cells_y
    }

    /// Side of a block in cells (default 2).
    pub fn block_cells(&self) -> usize {
        self.block_cells
    }

    /// Block columns (default 15).
    pub fn blocks_x(&self) -> usize {
        self.blocks_x
    }

    /// Block rows (default 7).
    pub fn blocks_y(&self) -> usize {
        self.blocks_y
    }

    /// Values of the cell histograms: `cells_y · cells_x · bins` (default 1,152).
    pub fn cells_len(&self) -> usize {
        self.cells_y * self.cells_x * self.bins
    }

    /// Values of one block: `block_cells² · bins` (default 36).
    pub fn block_len(&self) -> usize {
        self.block_cells * self.block_cells * self.bins
    }

    /// Number of blocks: `blocks_y · blocks_x` (default 105).
    pub fn blocks(&self) -> usize {
        self.blocks_y * self.blocks_x
    }

    /// Values of the block descriptor (default 3,780).
    pub fn descriptor_len(&self) -> usize {
        self.blocks() * self.block_len()
    }
}

/// Checks that a colour image has pixels and that its buffer matches its size.
fn check_rgb(image: &RgbImage) -> Result<()> {
    let pixels = image.width as usize * image.height as usize;
    if pixels == 0 || image.pixels.len() != pixels.saturating_mul(3) {
        return Err(crate::Error::ImageSize {
            width: image.width,
            height: image.height,
            expected: pixels.saturating_mul(3),
            found: image.pixels.len(),
        });
    }
    Ok(())
}

/// One frame's shift-HOG descriptor.
///
/// The cell histograms determine everything else: a table can store [`Self::cells`] (1,152
/// values by default) and rebuild the descriptor with [`Self::from_cells`].
#[derive(Clone, Debug, PartialEq)]
pub struct GlobalDescriptor {
    layout: HogLayout,
    cells: Vec<f32>,
    norms: Vec<f32>,
    blocks: Vec<f32>,
    energies: Vec<f32>,
}

impl GlobalDescriptor {
    /// The descriptor of the cell histograms `cells`, laid out `[cell row][cell column][bin]`.
    ///
    /// Fails if `cells` does not have [`HogLayout::cells_len`] values or one is not finite.
    pub fn from_cells(layout: HogLayout, cells: Vec<f32>) -> Result<GlobalDescriptor> {
        if cells.len() != layout.cells_len() {
            return Err(mismatch(
                "cell histograms",
                format!("{} values", layout.cells_len()),
                format!("{} values", cells.len()),
            ));
        }
        if let Some((index, v)) = cells.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(crate::Error::NotFinite {
                what: "cell histogram value",
                index,
                value: f64::from(*v),
            });
        }
        let (bins, b, cx) = (layout.bins, layout.block_cells, layout.cells_x);
        let mut norms = Vec::with_capacity(layout.blocks());
        let mut blocks = Vec::with_capacity(layout.descriptor_len());
        let mut energies = Vec::with_capacity(layout.blocks());
        for by in 0..layout.blocks_y {
            for bx in 0..layout.blocks_x {
                let start = blocks.len();
                for i in 0..b {
                    let at = ((by + i) * cx + bx) * bins;
                    blocks.extend_from_slice(&cells[at..at + b * bins]);
                }
                let block = &mut blocks[start..];
                let n = block.iter().map(|v| v * v).sum::<f32>().sqrt() + BLOCK_NORM_EPSILON;
                for v in block.iter_mut() {
                    *v /= n;
                }
                norms.push(n);
                energies.push(block.iter().map(|v| v * v).sum());
            }
        }
        Ok(GlobalDescriptor {
            layout,
            cells,
            norms,
            blocks,
            energies,
        })
    }

    /// The grid of this descriptor.
    pub fn layout(&self) -> &HogLayout {
        &self.layout
    }

    /// The cell histograms, `[cell row][cell column][bin]`, before block normalisation.
    pub fn cells(&self) -> &[f32] {
        &self.cells
    }

    /// The descriptor: `[block row][block column][cell row in block][cell column][bin]`, each
    /// block L2-normalised (3,780 values by default).
    pub fn blocks(&self) -> &[f32] {
        &self.blocks
    }

    /// The energy `‖v‖²` of every block after normalisation, `[block row][block column]`:
    /// just below 1 for a block with gradients, 0 for a flat one.
    pub fn block_energies(&self) -> &[f32] {
        &self.energies
    }

    /// The fixed-length descriptor vector, [`HogLayout::descriptor_len`] values (3,780 by
    /// default) whatever the frame's size: the same as [`Self::blocks`].
    pub fn values(&self) -> &[f32] {
        &self.blocks
    }

    /// The block grid the values lie on, `(columns, rows)`: `(15, 7)` by default.
    pub fn grid(&self) -> (usize, usize) {
        (self.layout.blocks_x, self.layout.blocks_y)
    }
}

/// Turns grey frames into [`GlobalDescriptor`]s, keeping its buffers from frame to frame (one
/// per thread; [`ShiftHog::describe_all`] makes one per rayon worker).
#[derive(Clone, Debug)]
pub struct HogDescriber {
    params: ShiftHogParams,
    layout: HogLayout,
    resizer: Resizer,
    small: Vec<u8>,
    g: Vec<f32>,
}

impl HogDescriber {
    /// A describer for `params`; fails if they do not [`validate`](ShiftHogParams::validate).
    pub fn new(params: &ShiftHogParams) -> Result<HogDescriber> {
        params.validate()?;
        Ok(HogDescriber {
            params: params.clone(),
            layout: params.layout()?,
            resizer: Resizer::new(),
            small: Vec::new(),
            g: Vec::new(),
        })
    }

    /// The descriptor of one grey frame of any size (see the module docs for the steps).
    ///
    /// Fails on an image whose buffer does not match its size or that has no pixels.
    pub fn describe(&mut self, image: &GrayImage) -> Result<GlobalDescriptor> {
        let l = self.layout;
        let (w, h) = (l.width_px, l.height_px);
        self.resizer.resize(image, w, h, &mut self.small)?;
        // Equalisation and gamma as one table from level to intensity.
        let eq = if self.params.equalise {
            equalisation_lut(&self.small)
        } else {
            std::array::from_fn(|v| v as u8)
        };
        let mut level = [0.0f32; 256];
        for (out, &e) in level.iter_mut().zip(&eq) {
            let v = f32::from(e) / 255.0;
            *out = if self.params.sqrt_gamma { v.sqrt() } else { v };
        }
        self.g.clear();
        self.g
            .extend(self.small.iter().map(|&p| level[usize::from(p)]));
        let g = &self.g;

        let bins = l.bins;
        let per_radian = bins as f32 / std::f32::consts::PI;
        let mut cells = vec![0.0f32; l.cells_len()];
        for y in 1..h.saturating_sub(1) {
            let (up, row, down) = (
                &g[(y - 1) * w..y * w],
                &g[y * w..(y + 1) * w],
                &g[(y + 1) * w..(y + 2) * w],
            );
            let cell_row = (y / l.cell_px) * l.cells_x;
            for x in 1..w - 1 {
                let gx = row[x + 1] - row[x - 1];
                let gy = down[x] - up[x];
                let m = (gx * gx + gy * gy).sqrt();
                if m == 0.0 {
                    continue;
                }
                let mut theta = gy.atan2(gx);
                if theta < 0.0 {
                    theta += std::f32::consts::PI;
                }
                if theta >= std::f32::consts::PI {
                    theta -= std::f32::consts::PI;
                }
                let a = theta * per_radian - 0.5;
                let floor = a.floor();
                let f = a - floor;
                let b0 = (floor as i64).rem_euclid(bins as i64) as usize;
                let b1 = if b0 + 1 == bins { 0 } else { b0 + 1 };
                let c = (cell_row + x / l.cell_px) * bins;
                cells[c + b0] += m * (1.0 - f);
                cells[c + b1] += m * f;
            }
        }
        GlobalDescriptor::from_cells(l, cells)
    }
}

/// The best shift of a comparison: query block `(y + dy, x + dx)` was matched with reference
/// block `(y, x)`, so the query's content lies `dx` blocks to the right of the reference's.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ShiftMatch {
    /// The similarity, penalty included.
    pub similarity: f32,
    /// Horizontal shift in blocks.
    pub dx: i32,
    /// Vertical shift in blocks.
    pub dy: i32,
}

/// What a prepared descriptor was prepared for: queries and references only meet if equal.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct MatchKey {
    layout: HogLayout,
    shift_x: usize,
    shift_y: usize,
}

/// Cells correlated per step of the kernel's inner loop (kept in registers across the bins).
const LANES: usize = 32;

/// Strides of the prepared forms (module docs, "Speed"). Every grid row is `row = cells_x +
/// pad` values wide, the last `pad` zero: a cell shifted off one end of its row lands in the
/// zeros at the end of its own row or of the row before, so a shift is one constant offset
/// into the query's arrays for the whole grid.
#[derive(Clone, Copy, Debug)]
struct Strides {
    /// Zero columns per row: the largest horizontal shift.
    pad: usize,
    /// Zero rows above and below the query's grids: the largest vertical shift.
    pad_y: usize,
    /// Values per row of every grid.
    row: usize,
    /// The cells of one bin of a reference: `cells_y · row`.
    cells: usize,
    /// One bin plane of a reference's cells: `cells` rounded up to [`LANES`] (zeros).
    ref_plane: usize,
    /// One bin plane of a query's cells: `(cells_y + 2·pad_y) · row`.
    query_plane: usize,
    /// A reference's block grid: `blocks_y · row`.
    ref_blocks: usize,
}

impl Strides {
    fn new(key: &MatchKey) -> Strides {
        let l = &key.layout;
        let row = l.cells_x + key.shift_x;
        let cells = l.cells_y * row;
        Strides {
            pad: key.shift_x,
            pad_y: key.shift_y,
            row,
            cells,
            ref_plane: cells.div_ceil(LANES) * LANES,
            query_plane: (l.cells_y + 2 * key.shift_y) * row,
            ref_blocks: l.blocks_y * row,
        }
    }

    /// Where query cell `(y, x)` of bin `b` is kept.
    fn query_cell(&self, b: usize, y: usize, x: usize) -> usize {
        self.pad + b * self.query_plane + (self.pad_y + y) * self.row + x
    }

    /// Length of a query's cells: every shift of every reference plane stays inside.
    fn query_cells_len(&self, bins: usize) -> usize {
        self.pad
            + (bins - 1) * self.query_plane
            + 2 * self.pad_y * self.row
            + self.pad
            + self.ref_plane
    }

    /// Offset of query cell (or block) `i + offset` met by reference cell (or block) `i`.
    fn offset(&self, dy: i32, dx: i32) -> usize {
        (self.pad as i32 + (self.pad_y as i32 + dy) * self.row as i32 + dx) as usize
    }
}

/// A map location's descriptor prepared for matching (see the module docs, "Speed").
#[derive(Clone, Debug, PartialEq)]
pub struct HogReference {
    key: MatchKey,
    /// `[bin][cell row][cell column]`, rows `row` wide, planes `ref_plane`, zero padding.
    cells: Vec<f32>,
    /// 1 / block norm, `[block row][block column]`, rows `row` wide, zero padding.
    inv: Vec<f32>,
    /// Σ of the block energies of the overlap, per shift (in [`ShiftHog::shifts`] order).
    energy: Vec<f32>,
}

/// A query frame's descriptor prepared for matching against many [`HogReference`]s.
#[derive(Clone, Debug, PartialEq)]
pub struct HogQuery {
    key: MatchKey,
    /// `pad` zeros, then `[bin][pad_y + cell row][cell column]` (rows `row` wide), then zeros.
    cells: Vec<f32>,
    /// `pad` zeros, then 1 / block norm, `[pad_y + block row][block column]`, then `pad` zeros.
    inv: Vec<f32>,
    /// Σ of the block energies of the query's side of the overlap, per shift.
    energy: Vec<f32>,
}

/// Scratch of the pair kernel: the cell correlations of one shift and their box sums.
#[derive(Clone, Debug)]
struct Scratch {
    cd: Vec<f32>,
    h: Vec<f32>,
    v: Vec<f32>,
}

impl Scratch {
    fn new(key: &MatchKey) -> Scratch {
        let st = Strides::new(key);
        Scratch {
            // Trailing zeros so that the horizontal box sums may read past the last cell.
            cd: vec![0.0; st.ref_plane + key.layout.block_cells],
            h: vec![0.0; st.cells],
            v: vec![0.0; st.ref_blocks],
        }
    }
}

/// `Σ a·b·c` in eight lanes (vectorised, and one fixed order: the same value on every thread).
fn dot3(a: &[f32], b: &[f32], c: &[f32]) -> f32 {
    let mut lanes = [0.0f32; 8];
    let (ca, cb, cc) = (a.chunks_exact(8), b.chunks_exact(8), c.chunks_exact(8));
    let tail: f32 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .zip(cc.remainder())
        .map(|((a, b), c)| a * b * c)
        .sum();
    for ((a, b), c) in ca.zip(cb).zip(cc) {
        for (((l, a), b), c) in lanes.iter_mut().zip(a).zip(b).zip(c) {
            *l += a * b * c;
        }
    }
    lanes.iter().sum::<f32>() + tail
}

/// The shift-HOG channel for one parameter set: describes frames, prepares them for matching
/// and compares them. Cheap to clone, `Sync`.
#[derive(Clone, Debug, PartialEq)]
pub struct ShiftHog {
    params: ShiftHogParams,
    key: MatchKey,
    /// `(dy, dx)` of every shift tried, smallest first (|dy|, then |dx|, then negative first),
    /// so that of two shifts scoring exactly the same the smaller is reported.
    shifts: Vec<(i32, i32)>,
}

fn signed_order(k: usize) -> impl Iterator<Item = i32> {
    (0..=k as i32).flat_map(|d| if d == 0 { vec![0] } else { vec![-d, d] })
}

impl ShiftHog {
    /// The channel for `params`; fails if they do not [`validate`](ShiftHogParams::validate).
    pub fn new(params: &ShiftHogParams) -> Result<ShiftHog> {
        params.validate()?;
        let key = MatchKey {
            layout: params.layout()?,
            shift_x: params.shift_x_blocks as usize,
            shift_y: params.shift_y_blocks as usize,
        };
        let shifts = signed_order(key.shift_y)
            .flat_map(|dy| signed_order(key.shift_x).map(move |dx| (dy, dx)))
            .collect();
        Ok(ShiftHog {
            params: params.clone(),
            key,
            shifts,
        })
    }

    /// The parameters.
    pub fn params(&self) -> &ShiftHogParams {
        &self.params
    }

    /// The grid descriptors are made on.
    pub fn layout(&self) -> &HogLayout {
        &self.key.layout
    }

    /// The `(dy, dx)` block shifts tried, in the order ties are resolved (smallest first).
    pub fn shifts(&self) -> &[(i32, i32)] {
        &self.shifts
    }

    /// A reusable describer (one per thread).
    pub fn describer(&self) -> HogDescriber {
        HogDescriber {
            params: self.params.clone(),
            layout: self.key.layout,
            resizer: Resizer::new(),
            small: Vec::new(),
            g: Vec::new(),
        }
    }

    /// The descriptor of one grey frame ([`HogDescriber::describe`] with fresh buffers).
    pub fn describe(&self, image: &GrayImage) -> Result<GlobalDescriptor> {
        self.describer().describe(image)
    }

    /// The descriptor of one colour frame: its BT.601 luma ([`RgbImage::to_gray`], exact for
    /// grey frames stored as colour), then [`Self::describe`].
    ///
    /// Fails on an image whose buffer does not match its size or that has no pixels.
    pub fn describe_rgb(&self, image: &RgbImage) -> Result<GlobalDescriptor> {
        check_rgb(image)?;
        self.describe(&image.to_gray())
    }

    /// The descriptors of many frames, in order, frames in parallel on the current rayon pool
    /// (identical for any number of threads). Fails with the error of the first failing frame
    /// in input order.
    pub fn describe_all(&self, images: &[GrayImage]) -> Result<Vec<GlobalDescriptor>> {
        let each: Vec<Result<GlobalDescriptor>> = images
            .par_iter()
            .map_init(|| self.describer(), |d, image| d.describe(image))
            .collect();
        each.into_iter().collect()
    }

    fn check_layout(&self, d: &GlobalDescriptor) -> Result<()> {
        if d.layout != self.key.layout {
            return Err(mismatch(
                "descriptor layout",
                format!("{:?}", self.key.layout),
                format!("{:?}", d.layout),
            ));
        }
        Ok(())
    }

    /// Row ranges of the overlap of shift `(dy, dx)`: reference block rows and columns.
    fn overlap(&self, dy: i32, dx: i32) -> (usize, usize, usize, usize) {
        let l = &self.key.layout;
        let (by, bx) = (l.blocks_y as i32, l.blocks_x as i32);
        (
            (-dy).max(0) as usize,
            (by - dy).min(by) as usize,
            (-dx).max(0) as usize,
            (bx - dx).min(bx) as usize,
        )
    }

    /// Σ of `energies` over the overlap of every shift, on the reference side (`side = 0`) or
    /// the query's (`side = 1`: the overlap moved by the shift).
    fn overlap_energies(&self, energies: &[f32], query_side: bool) -> Vec<f32> {
        let bx_n = self.key.layout.blocks_x;
        self.shifts
            .iter()
            .map(|&(dy, dx)| {
                let (y0, y1, x0, x1) = self.overlap(dy, dx);
                let (oy, ox) = if query_side { (dy, dx) } else { (0, 0) };
                let mut sum = 0.0f64;
                for y in y0..y1 {
                    let row = (y as i32 + oy) as usize * bx_n;
                    for x in x0..x1 {
                        sum += f64::from(energies[row + (x as i32 + ox) as usize]);
                    }
                }
                sum as f32
            })
            .collect()
    }

    /// `d` prepared as a map location.
    pub fn reference(&self, d: &GlobalDescriptor) -> Result<HogReference> {
        self.check_layout(d)?;
        let l = &self.key.layout;
        let st = Strides::new(&self.key);
        let mut cells = vec![0.0f32; l.bins * st.ref_plane];
        for y in 0..l.cells_y {
            for x in 0..l.cells_x {
                for b in 0..l.bins {
                    cells[b * st.ref_plane + y * st.row + x] =
                        d.cells[(y * l.cells_x + x) * l.bins + b];
                }
            }
        }
        let mut inv = vec![0.0f32; st.ref_blocks];
        for y in 0..l.blocks_y {
            for x in 0..l.blocks_x {
                inv[y * st.row + x] = 1.0 / d.norms[y * l.blocks_x + x];
            }
        }
        Ok(HogReference {
            key: self.key,
            cells,
            inv,
            energy: self.overlap_energies(&d.energies, false),
        })
    }

    /// The references of many descriptors, in order.
    pub fn references(&self, ds: &[GlobalDescriptor]) -> Result<Vec<HogReference>> {
        ds.iter().map(|d| self.reference(d)).collect()
    }

    /// `d` prepared as a query.
    pub fn query(&self, d: &GlobalDescriptor) -> Result<HogQuery> {
        self.check_layout(d)?;
        let l = &self.key.layout;
        let st = Strides::new(&self.key);
        let mut cells = vec![0.0f32; st.query_cells_len(l.bins)];
        for y in 0..l.cells_y {
            for x in 0..l.cells_x {
                for b in 0..l.bins {
                    cells[st.query_cell(b, y, x)] = d.cells[(y * l.cells_x + x) * l.bins + b];
                }
            }
        }
        let mut inv = vec![0.0f32; (l.blocks_y + 2 * st.pad_y) * st.row + 2 * st.pad];
        for y in 0..l.blocks_y {
            for x in 0..l.blocks_x {
                inv[st.pad + (st.pad_y + y) * st.row + x] = 1.0 / d.norms[y * l.blocks_x + x];
            }
        }
        Ok(HogQuery {
            key: self.key,
            cells,
            inv,
            energy: self.overlap_energies(&d.energies, true),
        })
    }

    /// The queries of many descriptors, in order.
    pub fn queries(&self, ds: &[GlobalDescriptor]) -> Result<Vec<HogQuery>> {
        ds.iter().map(|d| self.query(d)).collect()
    }

    fn check_key(&self, what: &'static str, key: &MatchKey) -> Result<()> {
        if *key != self.key {
            return Err(mismatch(
                what,
                format!("prepared for {:?}", self.key),
                format!("prepared for {key:?}"),
            ));
        }
        Ok(())
    }

    fn check_row(&self, q: &HogQuery, refs: &[HogReference], out: &[f32]) -> Result<()> {
        if out.len() != refs.len() {
            return Err(mismatch(
                "similarity output",
                format!("{} values (one per reference)", refs.len()),
                format!("{} values", out.len()),
            ));
        }
        self.check_key("query", &q.key)?;
        refs.iter()
            .try_for_each(|r| self.check_key("reference", &r.key))
    }

    /// The similarity of a query and a location, with the shift that gave it (module docs).
    pub fn best_shift(&self, q: &HogQuery, r: &HogReference) -> Result<ShiftMatch> {
        self.check_key("query", &q.key)?;
        self.check_key("reference", &r.key)?;
        Ok(self.kernel(q, r, &mut Scratch::new(&self.key)))
    }

    /// The similarity of a query and a location (module docs); allocates a small scratch, so
    /// for many locations use [`Self::similarities`].
    pub fn similarity(&self, q: &HogQuery, r: &HogReference) -> Result<f32> {
        Ok(self.best_shift(q, r)?.similarity)
    }

    /// The similarity of `q` to every reference, into `out` (one per reference), on this
    /// thread, allocating only one scratch for the whole row.
    pub fn similarities(&self, q: &HogQuery, refs: &[HogReference], out: &mut [f32]) -> Result<()> {
        self.check_row(q, refs, out)?;
        let mut scratch = Scratch::new(&self.key);
        for (o, r) in out.iter_mut().zip(refs) {
            *o = self.kernel(q, r, &mut scratch).similarity;
        }
        Ok(())
    }

    /// The similarity of `q` to the references `ids` of `refs` (a shortlist), into `out`
    /// (one per id), on this thread with one scratch.
    pub fn similarities_of(
        &self,
        q: &HogQuery,
        refs: &[HogReference],
        ids: &[u32],
        out: &mut [f32],
    ) -> Result<()> {
        if out.len() != ids.len() {
            return Err(mismatch("similarity output", ids.len(), out.len()));
        }
        self.check_key("query", &q.key)?;
        let mut scratch = Scratch::new(&self.key);
        for (o, &id) in out.iter_mut().zip(ids) {
            let r = refs
                .get(id as usize)
                .ok_or_else(|| mismatch("reference", format!("one of {}", refs.len()), id))?;
            self.check_key("reference", &r.key)?;
            *o = self.kernel(q, r, &mut scratch).similarity;
        }
        Ok(())
    }

    /// [`Self::similarities`] with the references split among the current rayon pool's
    /// threads (a live query against a large map); the same values for any thread count.
    pub fn par_similarities(
        &self,
        q: &HogQuery,
        refs: &[HogReference],
        out: &mut [f32],
    ) -> Result<()> {
        self.check_row(q, refs, out)?;
        const CHUNK: usize = 256;
        out.par_chunks_mut(CHUNK)
            .zip(refs.par_chunks(CHUNK))
            .for_each_init(
                || Scratch::new(&self.key),
                |scratch, (o, r)| {
                    for (o, r) in o.iter_mut().zip(r) {
                        *o = self.kernel(q, r, scratch).similarity;
                    }
                },
            );
        Ok(())
    }

    /// The similarity of `q` to every map location, one per reference in order: the scoring
    /// kernel of a live query ([`Self::similarities`] into a new vector).
    pub fn score_query(&self, q: &HogQuery, refs: &[HogReference]) -> Result<Vec<f32>> {
        let mut out = vec![0.0f32; refs.len()];
        self.similarities(q, refs, &mut out)?;
        Ok(out)
    }

    /// The similarity of every query to every reference, row-major (`queries.len()` rows of
    /// `refs.len()`), queries in parallel on the current rayon pool; identical for any number
    /// of threads (each value is computed by one thread in one fixed order; nothing is reduced
    /// across threads).
    pub fn score_matrix(&self, queries: &[HogQuery], refs: &[HogReference]) -> Result<Vec<f32>> {
        for q in queries {
            self.check_key("query", &q.key)?;
        }
        for r in refs {
            self.check_key("reference", &r.key)?;
        }
        let len = queries.len().checked_mul(refs.len()).ok_or_else(|| {
            mismatch(
                "score matrix",
                "at most usize::MAX values",
                format!("{} × {}", queries.len(), refs.len()),
            )
        })?;
        let mut out = vec![0.0f32; len];
        if refs.is_empty() {
            return Ok(out);
        }
        out.par_chunks_mut(refs.len())
            .zip(queries.par_iter())
            .for_each_init(
                || Scratch::new(&self.key),
                |scratch, (row, q)| {
                    for (o, r) in row.iter_mut().zip(refs) {
                        *o = self.kernel(q, r, scratch).similarity;
                    }
                },
            );
        Ok(out)
    }

    /// The pair kernel: every shift, factorised over cells (module docs, "Speed").
    fn kernel(&self, q: &HogQuery, r: &HogReference, s: &mut Scratch) -> ShiftMatch {
        let l = &self.key.layout;
        let st = Strides::new(&self.key);
        let (nb, bc) = (st.ref_blocks, l.block_cells);
        let penalty = self.params.shift_y_penalty;
        let mut best = ShiftMatch {
            similarity: f32::NEG_INFINITY,
            dx: 0,
            dy: 0,
        };
        for (k, &(dy, dx)) in self.shifts.iter().enumerate() {
            // Reference cell i meets query cell i + offset, in every bin plane.
            let offset = st.offset(dy, dx);
            // Cell correlations summed over the bins, LANES cells at a time in registers.
            for (c, out) in s.cd[..st.ref_plane].chunks_exact_mut(LANES).enumerate() {
                let mut acc = [0.0f32; LANES];
                for b in 0..l.bins {
                    let qa = offset + b * st.query_plane + c * LANES;
                    let ra = b * st.ref_plane + c * LANES;
                    let (qs, rs) = (&q.cells[qa..qa + LANES], &r.cells[ra..ra + LANES]);
                    for ((a, u), v) in acc.iter_mut().zip(qs).zip(rs) {
                        *a += u * v;
                    }
                }
                out.copy_from_slice(&acc);
            }
            // Box sums over the block's cells: along the rows, then down.
            let n = st.cells;
            s.h.copy_from_slice(&s.cd[..n]);
            for j in 1..bc {
                for (h, c) in s.h.iter_mut().zip(&s.cd[j..j + n]) {
                    *h += c;
                }
            }
            s.v.copy_from_slice(&s.h[..nb]);
            for i in 1..bc {
                for (v, h) in s.v.iter_mut().zip(&s.h[i * st.row..i * st.row + nb]) {
                    *v += h;
                }
            }
            // Weighted by both inverse norms; zero outside the overlap.
            let qi = &q.inv[offset..offset + nb];
            let dot = dot3(&s.v, &r.inv, qi);
            let c = dot / ((q.energy[k] * r.energy[k]).sqrt() + ENERGY_EPSILON)
                - penalty * dy.unsigned_abs() as f32;
            if c > best.similarity {
                best = ShiftMatch {
                    similarity: c,
                    dx,
                    dy,
                };
            }
        }
        best
    }
}

/// The similarity of two frames' descriptors under `params` (module docs): `a` is taken as the
/// query and `b` as the location; swapping them gives the same value with the shift negated
/// (up to rounding). A convenience that prepares both each call: to score one query against a
/// map, prepare once with [`ShiftHog::query`] / [`ShiftHog::references`] and use
/// [`ShiftHog::score_query`].
///
/// Fails on invalid parameters or descriptors made with another grid.
pub fn similarity(
    a: &GlobalDescriptor,
    b: &GlobalDescriptor,
    params: &ShiftHogParams,
) -> Result<f32> {
    let hog = ShiftHog::new(params)?;
    hog.similarity(&hog.query(a)?, &hog.reference(b)?)
}
