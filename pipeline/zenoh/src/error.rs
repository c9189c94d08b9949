//! larc over Zenoh's one error type: why a session could not be opened, a TLS file is not
//! usable, a message is not a larc message this process takes, or a node, `larc localize`,
//! `larc record` or `larc replay` stopped.
//!
//! Every message names what it is about (the option, the file, the key expression, the
//! message's table and metadata key, the traversal) and, where there is a choice, what would
//! be accepted. A wrapped error (an I/O error, Zenoh's, Arrow's, a TLS library's, a table's,
//! a stage's parameter check) is the variant's source, so that printing the chain (`{:#}` once
//! the binary holds it as an `anyhow::Error`, or [`chain`] here) reads
//! `publishing on larc/r/frames/t/0: <Zenoh's error>`.
//!
//! The stages' batch work and the maps and models they read (`larc_kernels`) and the live
//! localiser (`larc_runner::live`) return their crates' errors: [`Error::Kernels`] (and
//! [`Error::Filter`], which says whose scores) and [`Error::Runner`] carry them.

use std::path::PathBuf;

use larc_schemas::Table;

use crate::node::StageId;

/// `Result` with the larc-over-Zenoh [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// An error and its sources, as the binary prints it: for the notes of a node or `larc
/// localize` that report a bad sample and go on.
pub use larc_io::progress::error_chain as chain;

/// What can go wrong on the Zenoh side of larc.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    // Options.
    /// `--mode` that is not a Zenoh mode larc offers.
    #[error("--mode `{given}`: expected peer, client or router")]
    Mode { given: String },
    /// `--format` of `larc localize` that is not an estimate encoding.
    #[error("--format `{given}`: expected json or arrow")]
    Format { given: String },
    /// `--as` of `larc replay` that is not a key style.
    #[error("--as `{given}`: expected rmw_zenoh or bridge")]
    KeyStyle { given: String },

    // The Zenoh configuration.
    /// A `--tls-*` file that does not exist.
    #[error("{flag} {}: no such file", path.display())]
    NoTlsFile {
        /// `--tls-ca`, `--tls-cert` or `--tls-key`.
        flag: &'static str,
        path: PathBuf,
    },
    /// Certificates without an endpoint (the loopback defaults are `tcp/`).
    #[error(
        "TLS certificates were given but no endpoint: say where to listen or connect, e.g. --listen tls/0.0.0.0:7447 or --connect tls/HOST:7447"
    )]
    TlsWithoutEndpoint,
    /// A `tcp/` (or other) endpoint next to certificates.
    #[error(
        "`{endpoint}` is not a TLS endpoint: with --tls-ca/--tls-cert/--tls-key every endpoint is tls/HOST:PORT"
    )]
    NotTlsEndpoint { endpoint: String },
    /// `--listen` with `--mode client`.
    #[error("a Zenoh client does not listen; drop --listen or use --mode peer")]
    ClientListens,
    /// `--zenoh-config` that Zenoh does not read.
    #[error("{}: not a Zenoh configuration", path.display())]
    ConfigFile {
        path: PathBuf,
        #[source]
        source: zenoh::Error,
    },
    /// A value Zenoh's configuration does not take.
    #[error("zenoh configuration `{key}` = {value}")]
    ConfigValue {
        key: String,
        /// The value, as JSON.
        value: String,
        #[source]
        source: zenoh::Error,
    },
    /// No free port on loopback.
    #[error("finding a free loopback port")]
    FreePort(#[source] std::io::Error),

    // Sessions.
    /// A session that only listens and cannot be opened.
    #[error("opening a Zenoh session ({mode}; listen {listen:?})")]
    OpenSession {
        mode: &'static str,
        listen: Vec<String>,
        #[source]
        source: zenoh::Error,
    },
    /// The endpoints to connect to were not reached within the connect timeout (Zenoh's error
    /// is part of the message, followed by what to check).
    #[error(
        "cannot reach {} ({problem}): is a larc router or another peer listening there, with certificates this process trusts? (--connect-timeout waits longer)",
        connect.join(", ")
    )]
    Unreachable {
        connect: Vec<String>,
        problem: zenoh::Error,
    },
    /// A subscriber that cannot be declared.
    #[error("subscribing to {key}")]
    Subscribe {
        key: String,
        #[source]
        source: zenoh::Error,
    },
    /// A publisher that cannot be declared.
    #[error("declaring the publisher {key}")]
    DeclarePublisher {
        key: String,
        #[source]
        source: zenoh::Error,
    },
    /// A sample that cannot be published.
    #[error("publishing on {key}")]
    Publish {
        key: String,
        #[source]
        source: zenoh::Error,
    },
    /// The flush point ([`crate::declare_flush_point`]) that cannot be declared.
    #[error("declaring the flush point {key}")]
    FlushPoint {
        key: String,
        #[source]
        source: zenoh::Error,
    },

    // TLS files ([`crate::tls`]); `what` says which file it is (`the certificate authority
    // (--tls-ca, root_ca_certificate)`, …).
    /// A TLS file that cannot be read.
    #[error("{}: cannot read {what}", path.display())]
    ReadTlsFile {
        path: PathBuf,
        what: String,
        #[source]
        source: std::io::Error,
    },
    /// A TLS file that is a folder, a FIFO, ….
    #[error("{}: {kind}, not a PEM file ({what})", path.display())]
    TlsNotAFile {
        path: PathBuf,
        kind: &'static str,
        what: String,
    },
    /// A TLS file that is not valid PEM.
    #[error("{}: not valid PEM ({what})", path.display())]
    NotPem {
        path: PathBuf,
        what: String,
        #[source]
        source: rustls::pki_types::pem::Error,
    },
    /// A certificate file without a certificate.
    #[error(
        "{}: no certificate in it ({what}; expected a PEM -----BEGIN CERTIFICATE----- section, {found})",
        path.display()
    )]
    NoCertificate {
        path: PathBuf,
        what: String,
        /// What the file holds instead (`the file is empty`, `it holds PRIVATE KEY`, …).
        found: String,
    },
    /// A PEM certificate that X.509 does not parse.
    #[error(
        "{}: certificate {number} is not an X.509 certificate ({what})",
        path.display()
    )]
    NotX509 {
        path: PathBuf,
        /// Which certificate of the file, from 1.
        number: usize,
        what: String,
        #[source]
        source: x509_parser::nom::Err<x509_parser::error::X509Error>,
    },
    /// An expired certificate.
    #[error(
        "{}: the certificate `{subject}` expired on {not_after} ({what}); renew it (a peer would refuse it, and it would refuse its peers)",
        path.display()
    )]
    CertificateExpired {
        path: PathBuf,
        subject: String,
        not_after: x509_parser::time::ASN1Time,
        what: String,
    },
    /// A certificate that is not valid yet.
    #[error(
        "{}: the certificate `{subject}` is not valid before {not_before} ({what}); check this machine's clock or the certificate",
        path.display()
    )]
    CertificateNotYetValid {
        path: PathBuf,
        subject: String,
        not_before: x509_parser::time::ASN1Time,
        what: String,
    },
    /// A key file without a private key.
    #[error(
        "{}: no private key in it ({what}; expected a PEM PRIVATE KEY, RSA PRIVATE KEY or EC PRIVATE KEY section, {found})",
        path.display()
    )]
    NoPrivateKey {
        path: PathBuf,
        what: &'static str,
        /// What the file holds instead.
        found: String,
    },
    /// A private key of a kind TLS cannot sign with (the TLS library's reason is part of the
    /// message).
    #[error(
        "{}: a private key TLS cannot use ({problem}); larc takes RSA, ECDSA (P-256, P-384) and Ed25519 keys",
        path.display()
    )]
    UnusableKey {
        path: PathBuf,
        problem: rustls::Error,
    },
    /// A key that is not the certificate's.
    #[error(
        "{} is not the private key of the certificate {} (their public keys differ): give the key that was made with this certificate",
        key.display(),
        cert.display()
    )]
    KeyMismatch { cert: PathBuf, key: PathBuf },
    /// A certificate and key that TLS cannot use together for another reason.
    #[error("{} and {}: cannot be used together", cert.display(), key.display())]
    CertifiedKey {
        cert: PathBuf,
        key: PathBuf,
        #[source]
        source: rustls::Error,
    },

    // Table messages ([`crate::wire`]).
    /// A message without a metadata key it needs.
    #[error("{table} message without `{key}`")]
    MissingKey { table: Table, key: String },
    /// A metadata value that is not a number.
    #[error("{table} message: `{key}` = `{value}` is not a number")]
    NotANumber {
        table: Table,
        key: String,
        value: String,
        #[source]
        source: std::num::ParseIntError,
    },
    /// A message's shard or sequence number beyond what a node counts.
    #[error("{key}: `{name}` = {value}")]
    PositionRange {
        /// The message's key expression.
        key: String,
        /// `larc.shard` or `larc.seq`.
        name: &'static str,
        value: u64,
        #[source]
        source: std::num::TryFromIntError,
    },
    /// Writing a message's Arrow IPC stream failed (`step` says where).
    #[error("{step}")]
    Encode {
        /// `starting an Arrow IPC stream`, `writing an Arrow IPC batch`, ….
        step: &'static str,
        #[source]
        source: arrow_schema::ArrowError,
    },
    /// A batch whose columns are not its table's (a larc bug).
    #[error("a `{table}` batch whose columns are not the table's schema (a larc bug)")]
    WrongBatch { table: Table },
    /// A payload that is not an Arrow IPC stream.
    #[error("{origin}: not an Arrow IPC stream")]
    NotArrowStream {
        /// The key expression (or what else names the message).
        origin: String,
        #[source]
        source: arrow_schema::ArrowError,
    },
    /// Arrow IPC without larc's table metadata.
    #[error(
        "{origin}: an Arrow IPC stream without `larc.table` metadata; larc messages say which table they carry"
    )]
    NoTableMetadata { origin: String },
    /// A `larc.table` that names no table.
    #[error("{origin}: unknown table `{name}`")]
    UnknownTable { origin: String, name: String },
    /// A `larc.schema_version` that is not a number.
    #[error("{origin}: `larc.schema_version` is not a number")]
    SchemaVersion {
        origin: String,
        #[source]
        source: std::num::ParseIntError,
    },
    /// A batch of the stream that does not read.
    #[error("{origin}: a damaged Arrow IPC batch")]
    DamagedBatch {
        origin: String,
        #[source]
        source: arrow_schema::ArrowError,
    },

    // Camera messages ([`crate::camera`]).
    /// A payload that decodes as none of the ROS 2 image types it was tried as.
    #[error("{topic}: not a ROS 2 image message ({})", attempts.join("; "))]
    NotRosImage {
        /// The ROS topic.
        topic: String,
        /// Per type tried, why it is not that (`as sensor_msgs/msg/Image: …`).
        attempts: Vec<String>,
    },
    /// A ROS 2 sample that is not an image, under its key.
    #[error("key {key}")]
    RosSample {
        key: String,
        #[source]
        source: Box<Error>,
    },
    /// A larc message of another table on a camera key.
    #[error("{key}: a `{table}` message, not camera frames")]
    NotFrames { key: String, table: Table },

    // Nodes ([`crate::node`]).
    /// A stage that does not stream.
    #[error("`{name}` does not run as a node; node stages: {nodes}")]
    NotANode {
        name: String,
        /// The node stages, comma-separated.
        nodes: String,
    },
    /// A name that is no stage's.
    #[error(transparent)]
    UnknownStage(#[from] larc_kernels::stage::UnknownStage),
    /// A stage this code does not run as a node (a larc bug: [`crate::node::node_stage`]
    /// refuses it first).
    #[error("{stage} does not run as a node")]
    NotNodeStage { stage: StageId },
    /// The decode node finishes its traversals itself (a larc bug).
    #[error("decode finishes elsewhere")]
    DecodeFinishes,
    /// A `--set` without `=`.
    #[error("--set `{set}`: expected section.key=value")]
    SetSyntax { set: String },
    /// A `--set` key that does not name a section and a parameter.
    #[error("--set `{set}`: the key must name a section and a parameter")]
    SetKey { set: String },
    /// A `--set` for a section this node does not read.
    #[error(
        "--set `{set}`: the {stage} node {}; [{section}] is another stage's, so this would not act",
        match own {
            Some(own) => format!("reads only [{own}]"),
            None => "takes no parameters (its vocabulary is the map's)".to_owned(),
        }
    )]
    SetNotRead {
        set: String,
        stage: StageId,
        section: String,
        /// The section the node reads, if any.
        own: Option<&'static str>,
    },
    /// `--pipeline` that cannot be read.
    #[error("{}: cannot read the pipeline file", path.display())]
    ReadPipelineFile {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// `--pipeline` that is not TOML.
    #[error("{}: not valid TOML", path.display())]
    NotToml {
        path: PathBuf,
        #[source]
        source: toml::de::Error,
    },
    /// A section (with its `--set`s) that is not the stage's parameters.
    #[error("[{section}]: not valid parameters")]
    NotParameters {
        section: String,
        #[source]
        source: toml::de::Error,
    },
    /// The decode node without recordings.
    #[error("the decode node needs recordings or image folders to decode")]
    DecodeWithoutInputs,
    /// The words node without a vocabulary.
    #[error("the words node needs --vocabulary FILE (or --map RUN)")]
    WordsWithoutVocabulary,
    /// The score node without an index.
    #[error("the score node needs --index FILE (or --map RUN)")]
    ScoreWithoutIndex,
    /// The score node asked for group queries.
    #[error(
        "the score node scores image queries (tfidf.query = \"image\"); group queries need whole traversals: use `larc score`"
    )]
    ScoreGroupQueries,
    /// What a node loads at its start, missing when it is used (a larc bug).
    #[error("no {what}")]
    NotLoaded {
        /// `global channel`, `vocabulary` or `index`.
        what: &'static str,
    },
    /// A node without input tables (a larc bug).
    #[error("a node without inputs")]
    NodeWithoutInputs,
    /// A node that ran past `--timeout`.
    #[error("node {stage}: {done} of {wanted} traversals complete after {seconds:.0} s")]
    Timeout {
        stage: StageId,
        done: usize,
        /// `--exit-after` (0 when not given).
        wanted: usize,
        seconds: f64,
    },
    /// A message of a table this node does not subscribe to.
    #[error("{key}: a `{table}` message this node does not take")]
    NotTaken { key: String, table: Table },
    /// `larc.shards` that is not a number.
    #[error("{key}: bad larc.shards")]
    BadShards {
        key: String,
        #[source]
        source: std::num::ParseIntError,
    },
    /// `larc.shards = 0`: a traversal has at least one shard.
    #[error("{key}: larc.shards is 0")]
    NoShards { key: String },
    /// A `larc.provenance` that is not JSON.
    #[error("{origin}: `larc.provenance` is not JSON")]
    ProvenanceNotJson {
        origin: String,
        #[source]
        source: serde_json::Error,
    },
    /// A `larc.provenance` without a table.
    #[error("{origin}: `larc.provenance` names no table")]
    ProvenanceWithoutTable { origin: String },
    /// A traversal complete without the final end-of-stream of one of its inputs.
    #[error("no final end-of-stream of `{table}` for {traversal}")]
    NoFinalEnd { table: Table, traversal: String },
    /// Scores without their location catalogue.
    #[error("{origin}: no larc.locations metadata")]
    NoLocations { origin: String },
    /// A folder of `--persist` that cannot be made.
    #[error("{}: cannot create", path.display())]
    CreateFolder {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The temporary folder of a table that is not persisted cannot be made.
    #[error("cannot create a temporary folder")]
    TempFolder(#[source] std::io::Error),
    /// A sample, or the traversal it belongs to, that cannot be used: the node reports it
    /// (key and reason), drops the traversal and goes on serving. Every other error stops the
    /// node.
    #[error(transparent)]
    BadInput(Box<Error>),

    // `larc localize`.
    /// `--relocalise-after` that is not a threshold.
    #[error("--relocalise-after")]
    RelocaliseAfter(#[source] larc_hmm::Error),
    /// The localisation thread cannot be started.
    #[error("a one-thread pool for localisation")]
    ThreadPool(#[source] rayon::ThreadPoolBuildError),

    // `larc record` and `larc replay`.
    /// No key expression to record.
    #[error("give at least one --key KEYEXPR to record")]
    NoKeys,
    /// The recording's temporary file cannot be made.
    #[error("{}: cannot create the recording", path.display())]
    CreateRecording {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The MCAP writer cannot start.
    #[error("starting the MCAP file")]
    StartMcap(#[source] mcap::McapError),
    /// The MCAP writer cannot write a schema, channel or message.
    #[error(transparent)]
    WriteMcap(#[from] mcap::McapError),
    /// The MCAP writer cannot write its summary.
    #[error("finishing the MCAP file")]
    FinishMcap(#[source] mcap::McapError),
    /// The recording cannot be written, synced or measured.
    #[error("{}: cannot write", path.display())]
    WriteRecording {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The recording cannot be renamed to its name.
    #[error("{}: cannot rename into place", path.display())]
    RenameRecording {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A larc frame that has no ROS 2 message.
    #[error(transparent)]
    Cdr(#[from] cdr::Error),
    /// A recording without ROS 2 image messages to replay.
    #[error(
        "{}: no ROS 2 image messages (cdr) to replay{}",
        input.display(),
        if topics.is_empty() { String::new() } else { format!(" on {}", topics.join(", ")) }
    )]
    NothingToReplay {
        input: PathBuf,
        /// `--topic`s, if given.
        topics: Vec<String>,
    },

    // Errors of other larc crates, as they are (they name their file or origin).
    /// A table file, or a file's identity (boxed: the table error is large).
    #[error(transparent)]
    Table(Box<larc_io::tables::TableError>),
    /// A message's rows or metadata that are not its table's (boxed: large).
    #[error(transparent)]
    Schema(Box<larc_schemas::SchemaError>),
    /// The decode node's decoding (boxed: large).
    #[error(transparent)]
    Ingest(Box<larc_ingest::Error>),
    /// A recording to replay that does not read.
    #[error(transparent)]
    Mcap(#[from] larc_ingest::mcap_source::McapError),
    /// A stage's parameter check.
    #[error(transparent)]
    Keypoints(#[from] larc_keypoints::Error),
    #[error(transparent)]
    Histograms(#[from] larc_histograms::Error),
    #[error(transparent)]
    Tfidf(#[from] larc_tfidf::Error),
    #[error(transparent)]
    Hmm(#[from] larc_hmm::Error),
    #[error(transparent)]
    Global(#[from] larc_global::Error),
    /// Provenance or an estimate that does not serialise to JSON (a larc bug).
    #[error(transparent)]
    Json(#[from] serde_json::Error),
    /// The map of a run folder or the live localiser over it (`larc_runner::live`).
    #[error(transparent)]
    Runner(#[from] larc_runner::Error),
    /// An error of `larc_kernels`: a stage's batch work, reading a vocabulary or an index,
    /// making provenance.
    #[error(transparent)]
    Kernels(Box<larc_kernels::Error>),
    /// The filter over a traversal's scores failed (`larc_kernels::filter`); `origin` says
    /// whose scores.
    #[error("{origin}")]
    Filter {
        origin: String,
        #[source]
        source: Box<larc_kernels::Error>,
    },
}

// The large errors of other crates are boxed, so that every `Result` of this crate stays
// small; `?` boxes them.
impl From<larc_kernels::Error> for Error {
    fn from(e: larc_kernels::Error) -> Error {
        Error::Kernels(Box::new(e))
    }
}

impl From<larc_io::tables::TableError> for Error {
    fn from(e: larc_io::tables::TableError) -> Self {
        Error::Table(Box::new(e))
    }
}

impl From<larc_schemas::SchemaError> for Error {
    fn from(e: larc_schemas::SchemaError) -> Self {
        Error::Schema(Box::new(e))
    }
}

impl From<larc_ingest::Error> for Error {
    fn from(e: larc_ingest::Error) -> Self {
        Error::Ingest(Box::new(e))
    }
}

impl Error {
    /// This error as bad input of a node ([`Error::BadInput`]).
    pub(crate) fn bad_input(self) -> Error {
        match self {
            Error::BadInput(_) => self,
            e => Error::BadInput(Box::new(e)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_chain_reads_as_the_binary_prints_it() {
        let e = Error::ReadPipelineFile {
            path: "p.toml".into(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "gone"),
        };
        let text = chain(&e);
        assert_eq!(text, "p.toml: cannot read the pipeline file: gone");
        assert_eq!(format!("{:#}", anyhow::Error::from(e)), text);
        // A runner error keeps its own chain (a live frame that cannot be localised is noted
        // with it), and bad input reads as what it wraps.
        let runner = Error::from(larc_runner::Error::FrameWords {
            key: "cam".into(),
            source: Box::new(larc_runner::Error::Kernels(Box::new(
                larc_kernels::Error::ShortlistChannel,
            ))),
        });
        assert_eq!(
            chain(&runner),
            "cam: words: a shortlist needs a shift-HOG or regional map"
        );
        let bad = Error::NodeWithoutInputs.bad_input().bad_input();
        assert!(matches!(&bad, Error::BadInput(e) if matches!(**e, Error::NodeWithoutInputs)));
        assert_eq!(chain(&bad), "a node without inputs");
    }
}
