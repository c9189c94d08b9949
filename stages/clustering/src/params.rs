//! The clustering stage's parameters.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// How the hierarchy of cluster labels is built (thesis §2.2: "an unsupervised clustering
/// algorithm is applied to generate hierarchical categories of features").
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Hierarchical k-means, the vocabulary tree of Nistér & Stewénius (2006) as in DBoW2: the
    /// descriptors of every node are clustered again into k children.
    #[default]
    Tree,
    /// The thalamocortical clustering SeeAsYou used (Rodriguez, Whitson & Granger 2004): all
    /// descriptors are clustered into k, the winning centroid is subtracted, and the residuals
    /// are clustered again, one global set of k centroids per level.
    Residual,
}

impl Method {
    /// Every method name, for error messages.
    pub const NAMES: [&'static str; 2] = ["tree", "residual"];

    /// The name written to `larc.method` and accepted by `--method`.
    pub fn as_str(self) -> &'static str {
        match self {
            Method::Tree => "tree",
            Method::Residual => "residual",
        }
    }
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Method {
    type Err = Error;

    fn from_str(s: &str) -> Result<Method> {
        match s {
            "tree" => Ok(Method::Tree),
            "residual" => Ok(Method::Residual),
            _ => Err(Error::Param {
                name: "method",
                value: format!("{s:?}"),
                problem: format!(
                    "unknown method; expected one of {}",
                    Method::NAMES.join(", ")
                ),
            }),
        }
    }
}

/// Parameters of vocabulary training. The defaults are the issue's (the thesis does not state
/// SeeAsYou's branching factor or depth): k = 10 clusters per node, L = 3 levels.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Params {
    /// `tree` (hierarchical k-means) or `residual` (thalamocortical residual clustering).
    pub method: Method,
    /// Branching factor: clusters per node (tree) or per level (residual). At least 2.
    pub k: u32,
    /// Number of cluster levels L below the root; a label path has at most L labels.
    pub depth: u32,
    /// Seed of every random choice (k-means++ seeding and its subsample).
    pub seed: u64,
    /// Hard cap on Lloyd iterations per k-means run, so that training always terminates.
    pub max_iter: u32,
    /// Convergence tolerance: a k-means run stops when an iteration lowers the within-cluster
    /// sum of squared distances by no more than this fraction (or when no label changes).
    pub tolerance: f64,
    /// Tree: a node is split only when it holds at least `max(k, min_split)` descriptors;
    /// smaller nodes stay leaves. The root is always split.
    pub min_split: u32,
    /// k-means++ seeding looks at a stratified random subsample of at most this many
    /// descriptors of a node (0 = all). Lloyd iterations always use every descriptor.
    pub seed_sample: u32,
}

impl Default for Params {
    fn default() -> Self {
        Params {
            method: Method::Tree,
            k: 10,
            depth: 3,
            seed: 0,
            max_iter: 50,
            tolerance: 1e-4,
            min_split: 0,
            seed_sample: 65_536,
        }
    }
}

impl Params {
    /// Rejects parameters no vocabulary can be trained with.
    pub fn validate(&self) -> Result<()> {
        let bad = |name: &'static str, value: String, problem: &str| {
            Err(Error::Param {
                name,
                value,
                problem: problem.to_owned(),
            })
        };
        if self.k < 2 {
            return bad(
                "k",
                self.k.to_string(),
                "at least 2 clusters per node are needed",
            );
        }
        if self.depth < 1 {
            return bad(
                "depth",
                self.depth.to_string(),
                "at least 1 level is needed",
            );
        }
        if self.max_iter < 1 {
            return bad(
                "max_iter",
                self.max_iter.to_string(),
                "at least 1 iteration is needed",
            );
        }
        if !(self.tolerance.is_finite() && self.tolerance >= 0.0) {
            return bad(
                "tolerance",
                self.tolerance.to_string(),
                "must be a finite number >= 0",
            );
        }
        if self.seed_sample != 0 && self.seed_sample < self.k {
            return bad(
                "seed_sample",
                self.seed_sample.to_string(),
                "must be 0 (all descriptors) or at least k",
            );
        }
        match self.method {
            Method::Tree if tree_node_bound(self.k, self.depth).is_none() => bad(
                "depth",
                self.depth.to_string(),
                &format!(
                    "a tree with k = {} and this depth could have more nodes than 32-bit node ids can number",
                    self.k
                ),
            ),
            Method::Residual if residual_id_bound(self.k, self.depth).is_none() => bad(
                "depth",
                self.depth.to_string(),
                &format!(
                    "residual term ids are base-k numbers of `depth` digits and k^depth with k = {} exceeds 2^32",
                    self.k
                ),
            ),
            _ => Ok(()),
        }
    }

    /// The smallest node that is split further.
    pub(crate) fn split_threshold(&self) -> usize {
        self.k.max(self.min_split) as usize
    }
}

/// Number of nodes of a full tree (1 + k + … + k^L) if it fits in u32 ids.
pub(crate) fn tree_node_bound(k: u32, depth: u32) -> Option<u32> {
    let mut total: u64 = 1;
    let mut width: u64 = 1;
    for _ in 0..depth {
        width = width.checked_mul(u64::from(k))?;
        total = total.checked_add(width)?;
    }
    u32::try_from(total).ok()
}

/// k^L if every residual term id (a base-k number of L digits) fits in u32.
pub(crate) fn residual_id_bound(k: u32, depth: u32) -> Option<u64> {
    let mut total: u64 = 1;
    for _ in 0..depth {
        total = total.checked_mul(u64::from(k))?;
    }
    (total <= 1u64 << 32).then_some(total)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_impossible_values_do_not() {
        Params::default().validate().unwrap();
        let with = |f: fn(&mut Params)| {
            let mut p = Params::default();
            f(&mut p);
            p.validate().unwrap_err().to_string()
        };
        assert!(with(|p| p.k = 1).contains("`k` = 1"));
        assert!(with(|p| p.depth = 0).contains("`depth` = 0"));
        assert!(with(|p| p.max_iter = 0).contains("`max_iter`"));
        assert!(with(|p| p.tolerance = f64::NAN).contains("`tolerance`"));
        assert!(with(|p| p.tolerance = -1.0).contains("`tolerance`"));
        assert!(with(|p| p.seed_sample = 3).contains("`seed_sample`"));
        assert!(with(|p| p.depth = 10).contains("32-bit node ids"));
        let e = with(|p| {
            p.method = Method::Residual;
            p.depth = 10;
        });
        assert!(e.contains("exceeds 2^32"), "{e}");
        // 10^9 ids and 2^32 ids are still representable.
        let mut p = Params {
            depth: 9,
            ..Params::default()
        };
        p.validate().unwrap();
        p.method = Method::Residual;
        p.k = 2;
        p.depth = 32;
        p.validate().unwrap();
    }

    #[test]
    fn params_are_strict_json_and_method_names_parse() {
        let p: Params = serde_json::from_str(r#"{"k": 4, "method": "residual"}"#).unwrap();
        assert_eq!(p.k, 4);
        assert_eq!(p.method, Method::Residual);
        assert_eq!(p.depth, Params::default().depth);
        assert!(serde_json::from_str::<Params>(r#"{"branching": 4}"#).is_err());
        assert_eq!("tree".parse::<Method>().unwrap(), Method::Tree);
        let e = "kmeans".parse::<Method>().unwrap_err().to_string();
        assert!(e.contains("tree, residual"), "{e}");
    }
}
