//! Zenoh across machines, securely: a `larc router` listening on TLS with mutual
//! authentication, `larc localize` and `larc replay` reaching it with certificates signed by the
//! network's authority, and processes without such a certificate (or without TLS) refused.
//! Certificates are made when the test runs (rcgen), never committed; everything is on
//! loopback.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::zenoh_common::*;
use larc_e2e::*;

const LIMIT: Duration = Duration::from_secs(150);

/// A certificate and key of a process, as files.
struct Identity {
    cert: PathBuf,
    key: PathBuf,
}

impl Identity {
    fn args(&self, ca: &Path) -> Vec<String> {
        vec![
            "--tls-ca".into(),
            ca.display().to_string(),
            "--tls-cert".into(),
            self.cert.display().to_string(),
            "--tls-key".into(),
            self.key.display().to_string(),
        ]
    }
}

/// A certificate authority: its PEM file and what signs with it.
struct Authority {
    pem: PathBuf,
    issuer: rcgen::Issuer<'static, rcgen::KeyPair>,
}

fn authority(dir: &Path, name: &str) -> Authority {
    let mut params = rcgen::CertificateParams::new(Vec::<String>::new()).unwrap();
    params.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Unconstrained);
    params
        .distinguished_name
        .push(rcgen::DnType::CommonName, format!("larc test {name}"));
    let key = rcgen::KeyPair::generate().unwrap();
    let cert = params.self_signed(&key).unwrap();
    let pem = dir.join(format!("{name}.pem"));
    std::fs::write(&pem, cert.pem()).unwrap();
    Authority {
        pem,
        issuer: rcgen::Issuer::new(params, key),
    }
}

/// A process's certificate for `localhost`, signed by `ca`.
fn identity(dir: &Path, name: &str, ca: &Authority) -> Identity {
    let params = rcgen::CertificateParams::new(vec!["localhost".to_owned()]).unwrap();
    let key = rcgen::KeyPair::generate().unwrap();
    let cert = params.signed_by(&key, &ca.issuer).unwrap();
    let (cert_path, key_path) = (
        dir.join(format!("{name}.pem")),
        dir.join(format!("{name}.key")),
    );
    std::fs::write(&cert_path, cert.pem()).unwrap();
    std::fs::write(&key_path, key.serialize_pem()).unwrap();
    Identity {
        cert: cert_path,
        key: key_path,
    }
}

#[test]
fn localisation_over_mutual_tls_and_strangers_are_refused() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let pipeline = write_pipeline(dir, Some(5.8));
    local_run(dir, &pipeline, "map");
    let ca = authority(dir, "ca");
    let router_id = identity(dir, "router", &ca);
    let robot = identity(dir, "robot", &ca);
    let stranger_ca = authority(dir, "stranger-ca");
    let stranger = identity(dir, "stranger", &stranger_ca);

    let ep = format!("tls/localhost:{}", free_port());
    let args = |base: &[&str], id: &Identity| -> Vec<String> {
        let mut v: Vec<String> = base.iter().map(|s| (*s).to_owned()).collect();
        v.extend(id.args(&ca.pem));
        v
    };
    let mut router = Proc::start(
        "router",
        dir,
        &args(
            &["router", "--listen", &ep, "--duration", "150"],
            &router_id,
        ),
    );
    router.wait_for(1, |l| l.starts_with("router "), LIMIT);
    let mut loc = Proc::start(
        "localize",
        dir,
        &args(
            &[
                "localize",
                "--map",
                "map",
                "--topic",
                "0/**",
                "--count",
                "30",
                "--print",
                "--connect",
                &ep,
            ],
            &robot,
        ),
    );
    loc.wait_for(1, |l| l.contains("subscribed"), LIMIT);
    let input = fixture("gardens_point_day_right.mcap")
        .display()
        .to_string();
    let mut replay = Proc::start(
        "replay",
        dir,
        &args(
            &[
                "replay",
                &input,
                "--as",
                "rmw_zenoh",
                "--rate",
                "0",
                "--connect",
                &ep,
            ],
            &robot,
        ),
    );
    replay.success(LIMIT);
    loc.success(LIMIT);
    assert_eq!(loc.out_lines().len(), 30, "an estimate per frame, over TLS");

    // A certificate of another authority, and plain TCP, do not get in; they say where they
    // tried and fail instead of waiting forever.
    let stranger_run = larc_in(
        dir,
        args(
            &[
                "localize",
                "--map",
                "map",
                "--count",
                "1",
                "--connect",
                &ep,
                "--connect-timeout",
                "3",
            ],
            &stranger,
        ),
    );
    let err = stranger_run.failure();
    assert!(err.contains(&ep) && err.contains("cannot reach"), "{err}");
    let plain = ep.replacen("tls/", "tcp/", 1);
    let err = larc_in(
        dir,
        [
            "localize",
            "--map",
            "map",
            "--count",
            "1",
            "--connect",
            &plain,
            "--connect-timeout",
            "3",
        ],
    )
    .failure();
    assert!(err.contains(&plain), "{err}");
    // Certificates with a tcp/ endpoint are refused before anything opens.
    let err = larc_in(
        dir,
        args(&["localize", "--map", "map", "--connect", &plain], &robot),
    )
    .failure();
    assert!(err.contains("is not a TLS endpoint"), "{err}");
    router.kill();
}
