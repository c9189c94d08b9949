//! larc over Zenoh: stages as streaming nodes, live localisation, recording and replay.
//! (Batch runs across machines go on a cluster engine: [`larc_runner::ray`].)
//!
//! Everything that streams between processes goes through Zenoh (the `zenoh` crate, 1.x):
//! publications for table streams and estimates, a queryable per consumer for the flush
//! barrier. There is no private socket protocol.
//!
//! - [`wire`]: payloads. A table message is an Arrow IPC stream whose schema metadata carries
//!   `larc.table` and `larc.schema_version` (so a consumer checks what it got) and the stream
//!   position (`larc.traversal`, `larc.shard`, `larc.seq`); an end-of-stream message closes every
//!   shard.
//! - [`node`]: `larc node STAGE`, one stage as a Zenoh node.
//! - [`localize`]: `larc localize`, live localisation of a camera stream against a run's map.
//! - [`record`]: `larc record`, key expressions into an MCAP file, and `larc replay`, a
//!   recording's ROS 2 images published as `rmw_zenoh` or `zenoh-bridge-ros2dds` would.
//! - [`camera`]: camera messages as they arrive (larc frames, ROS 2 CDR images).
//! - [`sequence`]: sequence numbers of camera frames, and the gaps a consumer sees in them.
//!
//! `larc router` runs a Zenoh router in-process, for processes to meet at (no `zenohd`
//! needed).
//!
//! # Key expressions
//!
//! | key | what |
//! |---|---|
//! | `larc/<run>/<table>/<traversal>/<shard>` | a table stream (node mode) |
//! | `larc/localize/estimate` | default output of `larc localize` |
//! | `larc/flush/<zid>` | queryable of every larc consumer: publishers wait for it before closing ([`flush`]) |
//!
//! Names that are not valid key chunks (a traversal `bag:/camera/image` holds `/`) are
//! percent-encoded by [`key_chunk`].
//!
//! # Configuration
//!
//! [`ZenohOptions`] builds a `zenoh::Config` from Zenoh's own JSON5 file (`--zenoh-config`) or
//! from the common flags. The defaults are a safe local setup: listeners on loopback only,
//! multicast scouting off, so nothing leaves the machine unless asked to.

pub mod camera;
mod error;
pub mod localize;
pub mod node;
pub mod record;
pub mod sequence;
pub mod tls;
pub mod wire;

use std::net::TcpListener;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use zenoh::{Config, Session, Wait};

pub use error::{Error, Result, chain};

/// The port larc uses on loopback when nothing else is said (Zenoh's usual router port).
pub const DEFAULT_PORT: u16 = 7447;

/// How long a command waits for the endpoints it connects to, unless told otherwise
/// (`--connect-timeout`).
pub const DEFAULT_CONNECT_TIMEOUT: Duration = Duration::from_secs(10);

/// The root of every larc key expression.
pub const ROOT: &str = "larc";

/// The encoding of larc's Arrow IPC samples: the media type of the Arrow IPC streaming format,
/// so that a generic Zenoh tool (the Python client, a bridge, a recorder) knows what a sample is
/// without knowing larc.
pub const ARROW_ENCODING: &str = "application/vnd.apache.arrow.stream";

/// [`ARROW_ENCODING`] as a Zenoh encoding.
pub fn arrow_encoding() -> zenoh::bytes::Encoding {
    zenoh::bytes::Encoding::from(ARROW_ENCODING)
}

/// The Zenoh encoding of an MCAP message encoding (`cdr`, `json`, `arrow.ipc`, as `larc record`
/// writes them), for samples replayed from a recording.
pub fn encoding_of_mcap(message_encoding: &str) -> zenoh::bytes::Encoding {
    match message_encoding {
        "cdr" => zenoh::bytes::Encoding::APPLICATION_CDR,
        "json" => zenoh::bytes::Encoding::APPLICATION_JSON,
        "protobuf" => zenoh::bytes::Encoding::APPLICATION_PROTOBUF,
        "arrow.ipc" => arrow_encoding(),
        _ => zenoh::bytes::Encoding::ZENOH_BYTES,
    }
}

/// Zenoh session modes larc offers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    Peer,
    Client,
    Router,
}

impl Mode {
    fn as_str(self) -> &'static str {
        match self {
            Mode::Peer => "peer",
            Mode::Client => "client",
            Mode::Router => "router",
        }
    }
}

impl std::str::FromStr for Mode {
    type Err = Error;
    fn from_str(s: &str) -> Result<Mode> {
        match s {
            "peer" => Ok(Mode::Peer),
            "client" => Ok(Mode::Client),
            "router" => Ok(Mode::Router),
            other => Err(Error::Mode {
                given: other.to_owned(),
            }),
        }
    }
}

/// What a process does on the Zenoh network, which decides its defaults.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    /// `larc node`, `larc localize`, `larc record`, `larc replay`. Without `--listen` or
    /// `--connect`, the first one on a machine is a peer listening on `tcp/127.0.0.1:7447` and
    /// the others are its clients. A process that only connects is a client.
    Node,
    /// `larc router`: a router listening on `tcp/127.0.0.1:7447` unless told otherwise.
    Router,
}

/// How to join the Zenoh network: a configuration file, or the common flags. Flags given
/// together with a file override the file's values.
#[derive(Clone, Debug, Default)]
pub struct ZenohOptions {
    /// Zenoh's JSON5 configuration file.
    pub config: Option<PathBuf>,
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447` or `tcp/0.0.0.0:7447`.
    pub listen: Vec<String>,
    /// Endpoints to connect to, e.g. `tcp/192.168.1.10:7447`.
    pub connect: Vec<String>,
    pub mode: Option<Mode>,
    /// Multicast scouting (discovery of other Zenoh processes on the LAN); default off.
    pub scouting: Option<bool>,
    /// How long opening a session may wait for the endpoints it connects to before it fails
    /// naming them (default [`DEFAULT_CONNECT_TIMEOUT`]).
    pub connect_timeout: Option<Duration>,
    /// TLS with mutual authentication on every endpoint (which must then be `tls/`).
    pub tls: Option<Tls>,
}

/// The certificates of a process on a TLS network: every process has its own certificate and
/// key, signed by the network's certificate authority, and trusts only peers whose
/// certificates that authority signed (Zenoh's mutual TLS, `transport/link/tls`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Tls {
    /// The certificate authority (PEM) that signed every process's certificate.
    pub ca: PathBuf,
    /// This process's certificate (PEM); its names (or IP addresses) must match the host part
    /// of the endpoints others use to reach it.
    pub cert: PathBuf,
    /// This process's private key (PEM).
    pub key: PathBuf,
}

impl Tls {
    /// Sets Zenoh's TLS keys for listening and connecting with mutual authentication.
    fn configure(&self, config: &mut Config) -> Result<()> {
        for (flag, path) in [
            ("--tls-ca", &self.ca),
            ("--tls-cert", &self.cert),
            ("--tls-key", &self.key),
        ] {
            if !path.exists() {
                return Err(Error::NoTlsFile {
                    flag,
                    path: path.clone(),
                });
            }
        }
        let tls = "transport/link/tls";
        for (key, path) in [
            ("root_ca_certificate", &self.ca),
            ("listen_certificate", &self.cert),
            ("listen_private_key", &self.key),
            ("connect_certificate", &self.cert),
            ("connect_private_key", &self.key),
        ] {
            insert(
                config,
                &format!("{tls}/{key}"),
                serde_json::json!(path.display().to_string()),
            )?;
        }
        insert(
            config,
            &format!("{tls}/enable_mtls"),
            serde_json::json!(true),
        )
    }
}

/// A configuration with the endpoints it ended up with, for messages and for workers.
#[derive(Clone, Debug)]
pub struct Resolved {
    pub config: Config,
    pub mode: Mode,
    pub listen: Vec<String>,
    pub connect: Vec<String>,
}

/// A free TCP port on loopback, found by binding port 0 and releasing it (Zenoh listeners on
/// port 0 cannot tell the caller which port they got).
pub fn free_loopback_port() -> Result<u16> {
    let l = TcpListener::bind(("127.0.0.1", 0)).map_err(Error::FreePort)?;
    Ok(l.local_addr().map_err(Error::FreePort)?.port())
}

fn port_is_free(port: u16) -> bool {
    TcpListener::bind(("127.0.0.1", port)).is_ok()
}

fn insert(config: &mut Config, key: &str, value: serde_json::Value) -> Result<()> {
    let value = value.to_string();
    config
        .insert_json5(key, &value)
        .map_err(|source| Error::ConfigValue {
            key: key.to_owned(),
            value,
            source,
        })
}

impl ZenohOptions {
    /// How long opening a session waits for its endpoints.
    pub fn connect_timeout(&self) -> Duration {
        self.connect_timeout.unwrap_or(DEFAULT_CONNECT_TIMEOUT)
    }

    /// The configuration for a process of `role`.
    pub fn resolve(&self, role: Role) -> Result<Resolved> {
        let from_file = self.config.is_some();
        let mut config = match &self.config {
            Some(path) => Config::from_file(path).map_err(|source| Error::ConfigFile {
                path: path.clone(),
                source,
            })?,
            None => Config::default(),
        };
        let (mut listen, mut connect) = (self.listen.clone(), self.connect.clone());
        if let Some(tls) = &self.tls {
            // With certificates, every link is TLS: a tcp/ endpoint next to them would be an
            // open door, and the loopback defaults below are tcp/.
            if listen.is_empty() && connect.is_empty() {
                return Err(Error::TlsWithoutEndpoint);
            }
            if let Some(e) = listen
                .iter()
                .chain(&connect)
                .find(|e| !e.starts_with("tls/"))
            {
                return Err(Error::NotTlsEndpoint {
                    endpoint: e.clone(),
                });
            }
            tls.configure(&mut config)?;
        }
        if !from_file && listen.is_empty() && connect.is_empty() {
            let local = format!("tcp/127.0.0.1:{DEFAULT_PORT}");
            match role {
                Role::Router => listen.push(local),
                Role::Node if self.mode != Some(Mode::Client) && port_is_free(DEFAULT_PORT) => {
                    listen.push(local)
                }
                Role::Node => connect.push(local),
            }
        }
        // A process that only connects is a client: a router (or peer) relays for its clients,
        // whereas peers are expected to reach each other directly, which peers without a
        // listener cannot.
        let mode = match (self.mode, role) {
            (Some(m), _) => m,
            (None, Role::Router) => Mode::Router,
            (None, _) if listen.is_empty() && !from_file => Mode::Client,
            (None, _) => Mode::Peer,
        };
        if mode == Mode::Client && !listen.is_empty() {
            return Err(Error::ClientListens);
        }
        if self.mode.is_some() || !from_file {
            insert(&mut config, "mode", serde_json::json!(mode.as_str()))?;
        }
        // Without a file, the listen list is always written: Zenoh's own default for a peer is
        // every interface (`tcp/[::]:0`), which is not a safe default.
        if !listen.is_empty() || !from_file {
            insert(&mut config, "listen/endpoints", serde_json::json!(listen))?;
        }
        if !connect.is_empty() {
            insert(&mut config, "connect/endpoints", serde_json::json!(connect))?;
            // Opening the session waits for the endpoints, up to the timeout, and fails naming
            // them: a command never waits silently for a router that is not there.
            insert(
                &mut config,
                "connect/exit_on_failure",
                serde_json::json!(true),
            )?;
            let ms = i64::try_from(self.connect_timeout().as_millis()).unwrap_or(i64::MAX);
            insert(&mut config, "connect/timeout_ms", serde_json::json!(ms))?;
        }
        if self.scouting.is_some() || !from_file {
            insert(
                &mut config,
                "scouting/multicast/enabled",
                serde_json::json!(self.scouting.unwrap_or(false)),
            )?;
        }
        // What a configuration file says, for messages and for local workers.
        let endpoints = |key: &str| -> Vec<String> {
            config
                .get_json(key)
                .ok()
                .and_then(|j| serde_json::from_str::<serde_json::Value>(&j).ok())
                .and_then(|v| {
                    v.as_array().map(|a| {
                        a.iter()
                            .filter_map(|e| e.as_str().map(str::to_owned))
                            .collect()
                    })
                })
                .unwrap_or_default()
        };
        if listen.is_empty() {
            listen = endpoints("listen/endpoints");
        }
        if connect.is_empty() {
            connect = endpoints("connect/endpoints");
        }
        // TLS files are checked now, not when the first link is opened: a bad one would be
        // reported as an endpoint that cannot be reached, after the whole timeout.
        if listen.iter().chain(&connect).any(|e| e.starts_with("tls/")) {
            tls::check(&config)?;
        }
        Ok(Resolved {
            config,
            mode,
            listen,
            connect,
        })
    }

    /// Opens a session for `role`, saying first what it waits for.
    pub fn open(
        &self,
        role: Role,
        progress: &larc_io::progress::Progress,
    ) -> Result<(Session, Resolved)> {
        let resolved = self.resolve(role)?;
        if !resolved.connect.is_empty() {
            progress.note(&format!(
                "zenoh: connecting to {} (waiting up to {:.0} s)",
                resolved.connect.join(", "),
                self.connect_timeout().as_secs_f64()
            ));
        }
        let session = open(&resolved)?;
        Ok((session, resolved))
    }
}

/// Opens a session with a resolved configuration.
pub fn open(resolved: &Resolved) -> Result<Session> {
    zenoh::open(resolved.config.clone()).wait().map_err(|e| {
        if resolved.connect.is_empty() {
            Error::OpenSession {
                mode: resolved.mode.as_str(),
                listen: resolved.listen.clone(),
                source: e,
            }
        } else {
            Error::Unreachable {
                connect: resolved.connect.clone(),
                problem: e,
            }
        }
    })
}

/// Encodes a name as one key-expression chunk: letters, digits and `_-.:` stay, everything
/// else (`/`, `*`, `$`, `?`, `#`, `%`, spaces, non-ASCII) becomes `%XX` per UTF-8 byte.
pub fn key_chunk(name: &str) -> String {
    let mut out = String::with_capacity(name.len());
    for b in name.bytes() {
        if b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-' | b'.' | b':') {
            out.push(b as char);
        } else {
            out.push_str(&format!("%{b:02X}"));
        }
    }
    if out.is_empty() {
        out.push_str("%00");
    }
    out
}

/// The inverse of [`key_chunk`].
pub fn from_key_chunk(chunk: &str) -> String {
    let bytes = chunk.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i] == b'%'
            && let Some(hex) = chunk.get(i + 1..i + 3)
            && let Ok(b) = u8::from_str_radix(hex, 16)
        {
            if b != 0 || chunk.len() != 3 {
                out.push(b);
            }
            i += 3;
            continue;
        }
        out.push(bytes[i]);
        i += 1;
    }
    String::from_utf8_lossy(&out).into_owned()
}

/// The key prefix of a run: `larc/<run>`.
pub fn run_prefix(run: &str) -> String {
    format!("{ROOT}/{}", key_chunk(run))
}

/// A run id from a folder name: its key-safe characters, or `run`.
pub fn run_id_for(folder: &std::path::Path) -> String {
    let name = folder
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let cleaned: String = name
        .chars()
        .filter(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
        .collect();
    if cleaned.is_empty() {
        "run".to_owned()
    } else {
        cleaned
    }
}

/// Waits until a publisher has a matching subscriber (a `put` before the subscriber's
/// declaration has propagated is silently lost) or `timeout` passes; returns whether it matched.
pub fn wait_for_subscriber(publisher: &zenoh::pubsub::Publisher<'_>, timeout: Duration) -> bool {
    let deadline = Instant::now() + timeout;
    loop {
        if publisher
            .matching_status()
            .wait()
            .map(|s| s.matching())
            .unwrap_or(false)
        {
            return true;
        }
        if Instant::now() >= deadline {
            return false;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Declares this session's flush point, `larc/flush/<zid>`: every larc consumer (node, worker
/// inputs aside, `localize`, `record`) has one, so that publishers can wait for it ([`flush`]).
/// Consumers declare it after their subscribers (declarations travel in order), so a flush
/// point that answers a query is one whose subscribers a router already knows.
pub fn declare_flush_point(session: &Session) -> Result<zenoh::query::Queryable<()>> {
    let key = format!("{ROOT}/flush/{}", session.zid());
    session
        .declare_queryable(&key)
        .callback(|q| {
            let _ = q.reply(q.key_expr().clone(), Vec::<u8>::new()).wait();
        })
        .wait()
        .map_err(|source| Error::FlushPoint { key, source })
}

/// Waits until every larc consumer on the network has been handed everything this session
/// published before the call, or `timeout` passes; returns how many answered.
///
/// Zenoh flushes its queues when a session closes, but gives each batch only a keep-alive
/// period: a publisher that exits while a slow subscriber is still catching up can lose the tail
/// of its stream. A query travels behind the data on the same links at the same priority, and a
/// consumer's flush point answers only after its subscriber callbacks took what came before, so
/// an answer means delivery. (Subscribers that are not larc, e.g. ROS 2 nodes, do not answer.)
pub fn flush(session: &Session, timeout: Duration) -> usize {
    let Ok(replies) = session
        .get(format!("{ROOT}/flush/*"))
        .target(zenoh::query::QueryTarget::All)
        .consolidation(zenoh::query::ConsolidationMode::None)
        .timeout(timeout)
        .wait()
    else {
        return 0;
    };
    let mut answered = 0;
    while let Ok(r) = replies.recv() {
        answered += usize::from(r.result().is_ok());
    }
    answered
}

/// Nanoseconds since the Unix epoch, for latency stamps.
pub fn now_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| i64::try_from(d.as_nanos()).unwrap_or(i64::MAX))
        .unwrap_or(0)
}

/// A short name of this machine, for worker ids and progress lines.
pub fn hostname() -> String {
    std::env::var("HOSTNAME")
        .ok()
        .filter(|h| !h.is_empty())
        .or_else(|| {
            std::fs::read_to_string("/etc/hostname")
                .ok()
                .map(|h| h.trim().to_owned())
        })
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "host".to_owned())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn key_chunks_round_trip_and_are_single_chunks() {
        for name in ["day_left", "bag:/camera/image", "a b*c$d?e#f%g", "", "ü"] {
            let c = key_chunk(name);
            assert!(!c.contains('/') && !c.contains('*') && !c.is_empty(), "{c}");
            assert_eq!(from_key_chunk(&c), name, "{c}");
            zenoh::key_expr::KeyExpr::try_from(format!("larc/{c}/x")).unwrap();
        }
    }

    #[test]
    fn defaults_are_loopback_and_scouting_off() {
        let r = ZenohOptions {
            mode: Some(Mode::Client),
            ..Default::default()
        }
        .resolve(Role::Node)
        .unwrap();
        assert_eq!(r.mode, Mode::Client);
        assert_eq!(r.connect, vec![format!("tcp/127.0.0.1:{DEFAULT_PORT}")]);
        let r = ZenohOptions::default().resolve(Role::Router).unwrap();
        assert_eq!(r.listen, vec![format!("tcp/127.0.0.1:{DEFAULT_PORT}")]);
        assert_eq!(
            r.config.get_json("scouting/multicast/enabled").unwrap(),
            "false"
        );
        let err = ZenohOptions {
            mode: Some(Mode::Client),
            listen: vec!["tcp/127.0.0.1:1".into()],
            ..Default::default()
        }
        .resolve(Role::Node)
        .unwrap_err();
        assert!(matches!(err, Error::ClientListens), "{err}");
        assert!(err.to_string().contains("does not listen"), "{err}");
    }
}
