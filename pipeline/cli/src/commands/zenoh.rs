//! `larc node`, `larc localize`, `larc record`, `larc replay`, `larc router`: larc over Zenoh.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use larc_config::Profile;
use larc_io::progress::Progress;
use larc_zenoh::node::StageId;
use larc_zenoh::{Mode, Role, ZenohOptions};

fn parse_on_off(s: &str) -> Result<bool, String> {
    match s {
        "on" | "true" | "yes" => Ok(true),
        "off" | "false" | "no" => Ok(false),
        other => Err(format!("`{other}`: expected on or off")),
    }
}

fn parse_seconds(s: &str) -> Result<Duration, String> {
    s.trim_end_matches('s')
        .parse::<f64>()
        .ok()
        .filter(|v| v.is_finite() && *v >= 0.0)
        .map(Duration::from_secs_f64)
        .ok_or_else(|| format!("`{s}` is not a number of seconds"))
}

/// How to join the Zenoh network (every command of this family takes these).
#[derive(clap::Args, Debug, Clone, Default)]
pub struct ZenohArgs {
    /// A Zenoh configuration file (Zenoh's JSON5 format); the flags below override it.
    #[arg(long = "zenoh-config", value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// Listen on this endpoint, repeatable (tcp/0.0.0.0:7447 accepts other machines).
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Connect to this endpoint, repeatable (e.g. tcp/192.168.1.10:7447).
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Zenoh mode: peer, client or router.
    #[arg(long, value_name = "MODE")]
    pub mode: Option<Mode>,
    /// Multicast scouting on or off (default off: nothing is announced on the network).
    #[arg(long, value_parser = parse_on_off, value_name = "on|off")]
    pub scouting: Option<bool>,
    /// TLS with mutual authentication: the certificate authority (PEM) that signed every
    /// process's certificate. With --tls-cert and --tls-key; every endpoint is then tls/.
    #[arg(long, value_name = "PEM", requires_all = ["tls_cert", "tls_key"])]
    pub tls_ca: Option<PathBuf>,
    /// This process's certificate (PEM), signed by --tls-ca.
    #[arg(long, value_name = "PEM", requires_all = ["tls_ca", "tls_key"])]
    pub tls_cert: Option<PathBuf>,
    /// This process's private key (PEM).
    #[arg(long, value_name = "PEM", requires_all = ["tls_ca", "tls_cert"])]
    pub tls_key: Option<PathBuf>,
    /// Give up connecting after this many seconds, naming the endpoint (default 10).
    #[arg(long, value_parser = parse_seconds, value_name = "S")]
    pub connect_timeout: Option<Duration>,
}

impl ZenohArgs {
    fn options(&self) -> ZenohOptions {
        ZenohOptions {
            config: self.zenoh_config.clone(),
            listen: self.listen.clone(),
            connect: self.connect.clone(),
            mode: self.mode,
            scouting: self.scouting,
            connect_timeout: self.connect_timeout,
            tls: match (&self.tls_ca, &self.tls_cert, &self.tls_key) {
                (Some(ca), Some(cert), Some(key)) => Some(larc_zenoh::Tls {
                    ca: ca.clone(),
                    cert: cert.clone(),
                    key: key.clone(),
                }),
                _ => None,
            },
        }
    }
}

/// `larc router [--listen tcp/127.0.0.1:7447] [--duration S]`
#[derive(clap::Args, Debug)]
pub struct RouterArgs {
    /// Stop after this many seconds (default: run until interrupted).
    #[arg(long, value_parser = parse_seconds, value_name = "S")]
    pub duration: Option<Duration>,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

pub fn router(a: RouterArgs, progress: &Progress) -> anyhow::Result<()> {
    let mut options = a.zenoh.options();
    options.mode.get_or_insert(Mode::Router);
    let (session, resolved) = options.open(Role::Router, progress)?;
    progress.note(&format!(
        "router {} listening on {:?} (connect {:?})",
        session.zid(),
        resolved.listen,
        resolved.connect
    ));
    let started = Instant::now();
    loop {
        std::thread::sleep(Duration::from_millis(200));
        if a.duration.is_some_and(|d| started.elapsed() >= d) {
            return Ok(());
        }
    }
}

/// `larc node STAGE --run RUN_ID [INPUTS...] [--persist RUN_DIR]`
#[derive(clap::Args, Debug)]
pub struct NodeArgs {
    /// A stage that streams, by its name or an alias (an unknown or batch-only stage is
    /// refused with the list of those that stream).
    #[arg(value_parser = larc_zenoh::node::node_stage)]
    pub stage: StageId,
    /// global: the whole-image channel (shift_hog, regional, thumbnail), published and
    /// persisted as `larc run` names its descriptors (global/, regional/, thumbnail/).
    #[arg(long, value_parser = larc_global::Channel::parse)]
    pub channel: Option<larc_global::Channel>,
    /// decode: the recordings (MCAP files or image folders) to decode and publish.
    pub inputs: Vec<PathBuf>,
    /// The run id: tables go on larc/<RUN_ID>/<table>/<traversal>/<shard>.
    #[arg(long, value_name = "RUN_ID")]
    pub run: String,
    /// decode: one traversal name for all inputs (default: one per input, named after the file);
    /// other stages: only this traversal.
    #[arg(long)]
    pub traversal: Option<String>,
    /// decode: image topic (repeatable; default: the recording's only image topic).
    #[arg(long = "topic")]
    pub topics: Vec<String>,
    /// Also write every published table into this run folder (<table>/<traversal>.parquet).
    #[arg(long, value_name = "RUN_DIR")]
    pub persist: Option<PathBuf>,
    /// Take the stage's parameters from this pipeline file.
    #[arg(long, value_name = "PIPELINE.toml")]
    pub pipeline: Option<PathBuf>,
    /// Override a parameter: section.param=value (TOML value), repeatable.
    #[arg(long = "set")]
    pub sets: Vec<String>,
    /// words: the vocabulary table.
    #[arg(long)]
    pub vocabulary: Option<PathBuf>,
    /// score: the location index table.
    #[arg(long)]
    pub index: Option<PathBuf>,
    /// A run folder to take the vocabulary, index and pipeline.toml from.
    #[arg(long, value_name = "RUN")]
    pub map: Option<PathBuf>,
    /// decode: frames per message (32: the batches of the local stages).
    #[arg(long, default_value_t = 32, value_name = "N")]
    pub frames_per_message: usize,
    /// decode: messages per shard.
    #[arg(long, default_value_t = 8, value_name = "N")]
    pub shard_messages: usize,
    /// Exit after N traversals are complete (default: run until interrupted).
    #[arg(long, value_name = "N")]
    pub exit_after: Option<usize>,
    /// Fail if not done after S seconds.
    #[arg(long, value_parser = parse_seconds, value_name = "S")]
    pub timeout: Option<Duration>,
    /// decode: seconds to wait for a subscriber before publishing.
    #[arg(long, value_parser = parse_seconds, default_value = "10", value_name = "S")]
    pub wait: Duration,
    /// Input messages queued before the producer is slowed down.
    #[arg(long, default_value_t = 4, value_name = "N")]
    pub queue: usize,
    /// Print a JSON summary.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

/// The table a node takes from `--map RUN` (the words node the vocabulary, the score node the
/// location index), checked first: the map must be a run whose profile made it (thesis or
/// fused), and the table what the run's manifest records.
fn check_node_map(map: &std::path::Path, stage: StageId) -> anyhow::Result<()> {
    let (table, what) = match stage {
        StageId::Words => (
            "vocabulary.parquet",
            "the words node needs the map's vocabulary",
        ),
        StageId::Scores => (
            "location_index.parquet",
            "the score node needs the map's TF-IDF location index",
        ),
        _ => return Ok(()),
    };
    let pipeline = larc_config::PipelineFile::read(&map.join("pipeline.toml"), &[])
        .with_context(|| format!("--map {}: not a run folder", map.display()))?;
    let manifest = larc_io::run_folder::RunFolder::read_manifest(map)?;
    if manifest.owner_of(table).is_none() && !matches!(pipeline.profile, Profile::Thesis) {
        anyhow::bail!(
            "--map {}: {what} ({table}), which a run of profile {} does not make: it localises with whole-image descriptors (global/<traversal>.parquet), not visual words. This node needs a thesis map (`larc run PIPELINE --profile thesis --out RUN`), or give --{} FILE",
            map.display(),
            pipeline.profile.name(),
            if stage == StageId::Words {
                "vocabulary"
            } else {
                "index"
            }
        );
    }
    larc_io::run_folder::verify_files(map, &manifest, &[table.to_owned()])
        .with_context(|| format!("--map {}", map.display()))
}

pub fn node(a: NodeArgs, progress: &Progress) -> anyhow::Result<()> {
    // A parameter that would not act is refused before anything waits on the network.
    larc_zenoh::node::check_node_sets(a.stage, &a.sets)?;
    if let Some(map) = &a.map
        && a.vocabulary.is_none()
        && a.index.is_none()
    {
        check_node_map(map, a.stage)?;
    }
    let from_map = |name: &str| a.map.as_ref().map(|m| m.join(name));
    let options = larc_zenoh::node::NodeOptions {
        stage: a.stage,
        run: a.run,
        inputs: a.inputs,
        traversal: a.traversal,
        topics: a.topics,
        persist: a.persist,
        pipeline: a.pipeline.or_else(|| from_map("pipeline.toml")),
        sets: a.sets,
        vocabulary: a.vocabulary.or_else(|| from_map("vocabulary.parquet")),
        index: a.index.or_else(|| from_map("location_index.parquet")),
        channel: match (a.stage, a.channel) {
            (StageId::Global, c) => c.unwrap_or_default(),
            (stage, Some(_)) => {
                anyhow::bail!("--channel is the global node's; the {stage} node has no channel")
            }
            (_, None) => Default::default(),
        },
        frames_per_message: a.frames_per_message,
        shard_messages: a.shard_messages,
        exit_after: a.exit_after,
        timeout: a.timeout,
        wait: a.wait,
        queue: a.queue,
    };
    let (session, resolved) = a.zenoh.options().open(Role::Node, progress)?;
    progress.note(&format!(
        "node {}: {:?}, listen {:?}, connect {:?}",
        options.stage, resolved.mode, resolved.listen, resolved.connect
    ));
    let report = larc_zenoh::node::run_node(&session, &options, progress)?;
    // What was published reaches the larc nodes downstream before the session closes.
    larc_zenoh::flush(&session, Duration::from_secs(60));
    progress.note(&format!(
        "node {}: {} traversal(s) done, {} bad sample(s) reported and skipped",
        options.stage,
        report.traversals.len(),
        report.bad_samples
    ));
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&report)?);
    }
    Ok(())
}

/// `larc localize --map RUN [--topic KEYEXPR] [--publish KEYEXPR] [--format json|arrow]`
#[derive(clap::Args, Debug)]
pub struct LocalizeArgs {
    /// The run folder whose vocabulary, location index and pipeline.toml are the map.
    #[arg(long)]
    pub map: PathBuf,
    /// Camera key expression: larc frames (larc/RUN/frames/**), an rmw_zenoh topic
    /// (0/camera/image/compressed/**) or a zenoh-bridge-ros2dds topic (camera/image/compressed).
    #[arg(long, default_value = "camera/**", value_name = "KEYEXPR")]
    pub topic: String,
    /// Where to publish the estimates.
    #[arg(long, default_value = "larc/localize/estimate", value_name = "KEYEXPR")]
    pub publish: String,
    /// json or arrow (a one-row posteriors table per estimate).
    #[arg(long, default_value = "json")]
    pub format: larc_zenoh::localize::Format,
    /// Localise only the newest frame when frames come faster than they are processed.
    #[arg(long)]
    pub latest: bool,
    /// Stop after N estimates.
    #[arg(long, value_name = "N")]
    pub count: Option<u64>,
    /// Stop after S seconds.
    #[arg(long, value_parser = parse_seconds, value_name = "S")]
    pub duration: Option<Duration>,
    /// Also print every estimate as a JSON line on stdout.
    #[arg(long)]
    pub print: bool,
    /// Hand the belief over to a filter started afresh (uniform prior) when the frames since
    /// the belief stopped fitting them are this many nats likelier under the fresh one: a
    /// kidnapped or restarted robot is found again. Default ln 10⁴: a false alarm at most once
    /// per ~10,000 frames under a correct model (Page's CUSUM).
    #[arg(long, value_name = "NATS", default_value_t = larc_hmm::DEFAULT_LOST_AFTER)]
    pub relocalise_after: f64,
    /// Never relocalise: the thesis' filter exactly, as the offline route run.
    #[arg(long, conflicts_with = "relocalise_after")]
    pub no_relocalise: bool,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

pub fn localize(a: LocalizeArgs, progress: &Progress) -> anyhow::Result<()> {
    let (session, _) = a.zenoh.options().open(Role::Node, progress)?;
    let report = larc_zenoh::localize::run_live(
        &session,
        &larc_zenoh::localize::LiveOptions {
            map: a.map,
            topic: a.topic,
            publish: a.publish,
            format: a.format,
            latest: a.latest,
            count: a.count,
            duration: a.duration,
            print: a.print,
            relocalise_after: (!a.no_relocalise).then_some(a.relocalise_after),
        },
        progress,
        |line| outln!("{line}"),
    )?;
    let [p50, p90, p99, max] = report.processing_ms;
    let [l50, l90, l99, lmax] = report.latency_ms;
    // Also after Ctrl-C: the session's summary is its result.
    progress.note(&format!(
        "localize: {} estimates{} from {} source(s), {} relocalisation(s), {} reset(s); {} frame(s) never arrived ({} gap(s)), {} skipped for newer ones, {} bad message(s); processing ms p50 {p50:.1} p90 {p90:.1} p99 {p99:.1} max {max:.1}; arrival to publish ms p50 {l50:.1} p90 {l90:.1} p99 {l99:.1} max {lmax:.1}",
        report.estimates,
        if report.interrupted {
            " (interrupted)"
        } else {
            ""
        },
        report.sources,
        report.relocalisations,
        report.resets,
        report.frames_missed,
        report.gaps,
        report.frames_skipped,
        report.bad_messages
    ));
    Ok(())
}

/// `larc record --key KEYEXPR... --out FILE.mcap [--duration S] [--count N]`: until either, or
/// until interrupted (Ctrl-C, SIGTERM), which finishes the file.
#[derive(clap::Args, Debug)]
pub struct RecordArgs {
    /// Key expression to record, repeatable (e.g. 'camera/**', 'larc/**').
    #[arg(long = "key", required = true, num_args = 1.., value_name = "KEYEXPR")]
    pub keys: Vec<String>,
    /// The MCAP file to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Stop after S seconds.
    #[arg(long, value_parser = parse_seconds, value_name = "S")]
    pub duration: Option<Duration>,
    /// Stop after N messages.
    #[arg(long, value_name = "N")]
    pub count: Option<u64>,
    /// Print a JSON summary.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

pub fn record(a: RecordArgs, progress: &Progress) -> anyhow::Result<()> {
    let (session, _) = a.zenoh.options().open(Role::Node, progress)?;
    let report = larc_zenoh::record::record(
        &session,
        &larc_zenoh::record::RecordOptions {
            keys: a.keys,
            out: a.out,
            duration: a.duration,
            count: a.count,
        },
        progress,
    )?;
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        progress.note(&format!(
            "wrote {}{} ({} samples, {} messages, {} bytes): {}",
            report.out.display(),
            if report.interrupted {
                " (interrupted)"
            } else {
                ""
            },
            report.samples,
            report.messages,
            report.bytes,
            report
                .channels
                .iter()
                .map(|c| format!(
                    "{} ({} {}, {})",
                    c.topic,
                    c.messages,
                    c.encoding,
                    if c.schema.is_empty() {
                        "no schema"
                    } else {
                        &c.schema
                    }
                ))
                .collect::<Vec<_>>()
                .join(", ")
        ));
    }
    Ok(())
}

/// `larc replay FILE.mcap [--as rmw_zenoh|bridge] [--domain 0] [--rate 1]`
#[derive(clap::Args, Debug)]
pub struct ReplayArgs {
    /// The recording (MCAP with ROS 2 CompressedImage or Image messages).
    pub input: PathBuf,
    /// Topic to replay, repeatable (default: every ROS 2 image topic).
    #[arg(long = "topic")]
    pub topics: Vec<String>,
    /// Key expressions as rmw_zenoh (<domain>/<topic>/<type>/<hash>) or as
    /// zenoh-bridge-ros2dds (the topic) writes them.
    #[arg(long = "as", default_value = "rmw_zenoh", value_name = "STYLE")]
    pub style: larc_zenoh::record::KeyStyle,
    /// ROS domain id (rmw_zenoh keys).
    #[arg(long, default_value_t = 0)]
    pub domain: u32,
    /// Speed relative to the recording (0: as fast as the subscribers take the messages).
    #[arg(long, default_value_t = 1.0)]
    pub rate: f64,
    /// Seconds to wait for a subscriber before the first message.
    #[arg(long, value_parser = parse_seconds, default_value = "10", value_name = "S")]
    pub wait: Duration,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

pub fn replay(a: ReplayArgs, progress: &Progress) -> anyhow::Result<()> {
    if !(a.rate.is_finite() && a.rate >= 0.0) {
        anyhow::bail!(
            "--rate {}: expected a speed ≥ 0 (0: as fast as possible)",
            a.rate
        );
    }
    let (session, _) = a.zenoh.options().open(Role::Node, progress)?;
    let report = larc_zenoh::record::replay(
        &session,
        &larc_zenoh::record::ReplayOptions {
            input: a.input,
            topics: a.topics,
            style: a.style,
            domain: a.domain,
            rate: a.rate,
            wait: a.wait,
        },
        progress,
    )?;
    progress.note(&format!(
        "replayed {} messages on {}{}",
        report.messages,
        report.keys.join(", "),
        if report.unheard > 0 {
            format!(
                "; {} of them while no subscriber was reachable (lost)",
                report.unheard
            )
        } else {
            String::new()
        }
    ));
    Ok(())
}
