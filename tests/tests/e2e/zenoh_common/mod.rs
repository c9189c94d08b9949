//! Helpers of the Zenoh end-to-end tests: free loopback ports, `larc` processes whose stderr is
//! watched line by line, bounded waits, and run-folder comparison.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use larc_e2e::*;

/// A free TCP port on 127.0.0.1 (bound to port 0 and released; Zenoh listeners cannot be asked
/// for port 0 and tell which port they got).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind(("127.0.0.1", 0))
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// `tcp/127.0.0.1:<free port>`.
pub fn endpoint() -> String {
    format!("tcp/127.0.0.1:{}", free_port())
}

/// A running `larc` whose stderr (and, if asked, stdout) lines are collected as they come.
/// Killed when dropped.
pub struct Proc {
    pub name: String,
    child: Child,
    pub stderr: Arc<Mutex<Vec<String>>>,
    pub stdout: Arc<Mutex<Vec<String>>>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

fn collect(
    r: impl std::io::Read + Send + 'static,
    into: Arc<Mutex<Vec<String>>>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        for line in BufReader::new(r).lines() {
            match line {
                Ok(l) => into.lock().unwrap().push(l),
                Err(_) => break,
            }
        }
    })
}

impl Proc {
    /// Starts `larc ARGS` in `dir`.
    pub fn start<S: AsRef<std::ffi::OsStr>>(name: &str, dir: &Path, args: &[S]) -> Proc {
        let mut child = Command::new(larc_bin())
            .current_dir(dir)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start larc");
        let stderr = Arc::new(Mutex::new(Vec::new()));
        let stdout = Arc::new(Mutex::new(Vec::new()));
        let threads = vec![
            collect(child.stderr.take().unwrap(), stderr.clone()),
            collect(child.stdout.take().unwrap(), stdout.clone()),
        ];
        Proc {
            name: name.to_owned(),
            child,
            stderr,
            stdout,
            threads,
        }
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// stderr so far.
    pub fn err_text(&self) -> String {
        self.stderr.lock().unwrap().join("\n")
    }

    /// stdout lines so far.
    pub fn out_lines(&self) -> Vec<String> {
        self.stdout.lock().unwrap().clone()
    }

    /// Number of stderr lines matching `pred` so far.
    pub fn count(&self, pred: impl Fn(&str) -> bool) -> usize {
        self.stderr
            .lock()
            .unwrap()
            .iter()
            .filter(|l| pred(l))
            .count()
    }

    /// Waits until `n` stderr lines match `pred`; panics after `timeout`, or when the
    /// process exits first.
    pub fn wait_for(&mut self, n: usize, pred: impl Fn(&str) -> bool, timeout: Duration) {
        let deadline = Instant::now() + timeout;
        loop {
            if self.count(&pred) >= n {
                return;
            }
            if let Ok(Some(status)) = self.child.try_wait() {
                std::thread::sleep(Duration::from_millis(200));
                if self.count(&pred) >= n {
                    return;
                }
                panic!(
                    "{} exited ({status}) before the expected output:\n{}",
                    self.name,
                    self.err_text()
                );
            }
            assert!(
                Instant::now() < deadline,
                "{}: the expected output did not come within {timeout:?}:\n{}",
                self.name,
                self.err_text()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Waits for the process to exit; kills it and panics after `timeout`.
    pub fn wait(&mut self, timeout: Duration) -> ExitStatus {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                for t in self.threads.drain(..) {
                    let _ = t.join();
                }
                return status;
            }
            if Instant::now() >= deadline {
                let _ = self.child.kill();
                let _ = self.child.wait();
                panic!(
                    "{} did not finish within {timeout:?}:\n{}",
                    self.name,
                    self.err_text()
                );
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Waits for a successful exit.
    pub fn success(&mut self, timeout: Duration) {
        let status = self.wait(timeout);
        assert!(
            status.success(),
            "{} failed ({status}):\n{}",
            self.name,
            self.err_text()
        );
    }

    /// SIGKILL.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
        }
        let _ = self.child.wait();
    }
}

/// A Zenoh client session of the test's own, connected to `ep` only (no scouting).
pub fn client_session(ep: &str) -> zenoh::Session {
    use zenoh::Wait;
    let mut config = zenoh::Config::default();
    config.insert_json5("mode", "\"client\"").unwrap();
    config
        .insert_json5("connect/endpoints", &format!("[\"{ep}\"]"))
        .unwrap();
    config
        .insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    zenoh::open(config).wait().unwrap()
}

/// Waits until `n` larc consumers reachable through the router at `ep` are subscribed: their
/// flush points (`larc/flush/<zid>`, declared after their subscribers) answer a query sent
/// through the router, which therefore knows their subscriptions. A consumer that printed
/// "subscribed" may not be known to the router yet: a publisher starting then can have its
/// first samples routed to the others only. Progress, not time: this returns as soon as the
/// router knows them, on any machine.
pub fn wait_for_consumers(ep: &str, n: usize, timeout: Duration) {
    use zenoh::Wait;
    let session = client_session(ep);
    let deadline = Instant::now() + timeout;
    loop {
        let replies = session
            .get("larc/flush/*")
            .target(zenoh::query::QueryTarget::All)
            .consolidation(zenoh::query::ConsolidationMode::None)
            .timeout(Duration::from_secs(2))
            .wait()
            .unwrap();
        // One answer per flush point (each answers with the query's key).
        let mut answered = 0;
        while let Ok(r) = replies.recv() {
            answered += usize::from(r.result().is_ok());
        }
        if answered >= n {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "{answered} of {n} consumers known to the router at {ep} within {timeout:?}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A pipeline file over the Gardens Point fixtures, day_left the map and day_right the query,
/// optionally only the first `seconds` of each recording.
pub fn write_pipeline(dir: &Path, seconds: Option<f64>) -> PathBuf {
    write_pipeline_with_profile(dir, seconds, "thesis")
}

/// [`write_pipeline`] with another profile.
pub fn write_pipeline_with_profile(dir: &Path, seconds: Option<f64>, profile: &str) -> PathBuf {
    let end = seconds
        .map(|s| format!("end = \"+{s}\"\n"))
        .unwrap_or_default();
    let fixture_path = |t: &str| {
        fixture(&format!("gardens_point_{t}.mcap"))
            .canonicalize()
            .unwrap()
    };
    let text = format!(
        "profile = \"{profile}\"\n[inputs.day_left]\npath = \"{}\"\n{end}\n[inputs.day_right]\npath = \"{}\"\n{end}\n\
         [roles]\nvocabulary = [\"day_left\"]\nreference = [\"day_left\"]\nqueries = [\"day_right\"]\n",
        fixture_path("day_left").display(),
        fixture_path("day_right").display()
    );
    let p = dir.join("pipeline.toml");
    std::fs::write(&p, text).unwrap();
    p
}

/// Every Parquet file under `dir`, as paths relative to it, sorted.
pub fn parquet_files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x == "parquet") {
                out.push(p.strip_prefix(dir).unwrap().to_path_buf());
            }
        }
    }
    out.sort();
    out
}

/// Asserts that two run folders hold the same Parquet files with the same bytes; returns how
/// many were compared.
pub fn assert_same_tables(a: &Path, b: &Path) -> usize {
    let fa = parquet_files(a);
    let fb = parquet_files(b);
    assert_eq!(fa, fb, "the run folders hold different tables");
    assert!(!fa.is_empty());
    let differ: Vec<String> = fa
        .iter()
        .filter(|f| !same_bytes(&a.join(f), &b.join(f)))
        .map(|f| f.display().to_string())
        .collect();
    assert!(differ.is_empty(), "tables that differ: {differ:?}");
    fa.len()
}

/// `larc ARGS` in `dir`, which must succeed within `LOCAL_LIMIT`.
pub fn larc_ok<S: AsRef<std::ffi::OsStr>>(dir: &Path, args: &[S]) {
    Proc::start("larc", dir, args).success(LOCAL_LIMIT);
}

/// How long a local (non-Zenoh) command of these tests may take.
pub const LOCAL_LIMIT: Duration = Duration::from_secs(120);

/// `larc run PIPELINE --out OUT -q` in `dir`.
pub fn local_run(dir: &Path, pipeline: &Path, out: &str) {
    larc_ok(
        dir,
        &[
            "run".as_ref(),
            pipeline.as_os_str(),
            "--out".as_ref(),
            out.as_ref(),
            "-q".as_ref(),
        ],
    );
}

/// The test's camera: ROS 2 CompressedImage messages on an rmw_zenoh key, each with the
/// attachment (sequence number, source time) `larc replay` gives it, published with
/// congestion control Block (nothing dropped).
pub struct Camera {
    _session: zenoh::Session,
    publisher: zenoh::pubsub::Publisher<'static>,
    gid: [u8; 16],
}

impl Camera {
    /// A camera publishing as publisher `gid`.
    pub fn connect(ep: &str, gid: [u8; 16]) -> Camera {
        use zenoh::Wait;
        let session = client_session(ep);
        let key = larc_zenoh::record::ros_key(
            larc_zenoh::record::KeyStyle::RmwZenoh,
            0,
            "/camera/image/compressed",
            "sensor_msgs/msg/CompressedImage",
        );
        let publisher = session
            .declare_publisher(key)
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .encoding(zenoh::bytes::Encoding::APPLICATION_CDR)
            .wait()
            .unwrap();
        assert!(
            larc_zenoh::wait_for_subscriber(&publisher, Duration::from_secs(150)),
            "the localizer's subscription never arrived"
        );
        Camera {
            _session: session,
            publisher,
            gid,
        }
    }

    pub fn publish(&self, seq: u64, m: &TestMessage) {
        use zenoh::Wait;
        self.publisher
            .put(m.data.clone())
            .attachment(larc_zenoh::sequence::attachment(
                seq,
                i64::try_from(m.log_time).unwrap(),
                &self.gid,
            ))
            .wait()
            .unwrap();
    }
}
