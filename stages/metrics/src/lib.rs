//! The metrics stage: how well scores and filtered beliefs localise, in the thesis' terms.
//!
//! [`retrieval`] evaluates LA-R scores (thesis chapter 3: forced-choice accuracy, Recall@K,
//! ROC and precision–recall); [`route`] evaluates LA-RC posteriors along a route (chapter 4:
//! accuracy and entropy per step of multi-start runs, misses). Both count against one
//! [`truth::TruthTable`]: each query's true locations, resolved once.

pub mod retrieval;
pub mod route;
pub mod truth;
